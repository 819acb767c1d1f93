"""Token representation of GP programs: opcodes, the ``Programs`` pytree and ``GPConfig``.

A program is a postfix (reverse Polish) token string of fixed length ``L``: an int32 opcode array
plus a float32 constants array of the same length (the constant is read only for ``ERC`` tokens
and is 0 elsewhere). The program's tokens come first, then ``PAD`` up to ``L``. An individual is
four programs, one per motor program in ``PROGRAM_NAMES`` order.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

INPUT_NAMES: tuple[str, ...] = (
    "phi",
    "phidot",
    "z",
    "ax",
    "ay",
    "az",
    "gx",
    "gy",
    "gz",
    "t_own",
    "t_other",
)
"""Order of the controller input vector (11 floats). Controller 1 reads only the first three."""

N_INPUTS = len(INPUT_NAMES)
N_OPEN_LOOP_INPUTS = 3  # phi, phidot, z (eq. 6)

PROGRAM_NAMES: tuple[str, ...] = ("hip_roll", "hip_yaw", "hip_pitch", "knee")
N_PROGRAMS = len(PROGRAM_NAMES)

# ---- opcode table ---------------------------------------------------------------------------
# Layout (contiguous ranges so the interpreter classifies a token with two compares):
#   0            PAD (after the program's end)
#   1..11        inputs, INPUT_NAMES order
#   12..21       the ten angle constants of eq. 6 (own opcodes, so they are drawn as often as
#                any other terminal, as the paper intends)
#   22           the constant 0
#   23           ERC: ephemeral random constant, value in the consts array
#   24..28       unary functions
#   29..32       binary functions
PAD = 0
IN_FIRST = 1
ANGLE_VALUES: tuple[float, ...] = (
    -math.pi / 6,
    -math.pi / 4,
    -math.pi / 3,
    -math.pi / 2,
    -math.pi,
    math.pi / 6,
    math.pi / 4,
    math.pi / 3,
    math.pi / 2,
    math.pi,
)
ANGLE_NAMES: tuple[str, ...] = (
    "-pi/6",
    "-pi/4",
    "-pi/3",
    "-pi/2",
    "-pi",
    "pi/6",
    "pi/4",
    "pi/3",
    "pi/2",
    "pi",
)
ANGLE_FIRST = IN_FIRST + N_INPUTS  # 12
ZERO = ANGLE_FIRST + len(ANGLE_VALUES)  # 22
ERC = ZERO + 1  # 23
SIN, COS, EXP, SIGMOID, STEP = range(ERC + 1, ERC + 6)  # 24..28
ADD, SUB, MUL, DIV = range(STEP + 1, STEP + 5)  # 29..32
N_OPS = DIV + 1

UNARY_FIRST, BINARY_FIRST = SIN, ADD
FUNCTION_OPS: tuple[int, ...] = (SIN, COS, MUL, ADD, SUB, DIV, EXP, SIGMOID, STEP)  # eq. 3
N_FUNCTIONS = len(FUNCTION_OPS)

OP_NAMES: tuple[str, ...] = (
    ("PAD",)
    + INPUT_NAMES
    + ANGLE_NAMES
    + ("0", "ERC", "sin", "cos", "exp", "sigmoid", "step", "+", "-", "*", "/")
)
assert len(OP_NAMES) == N_OPS

ARITY = np.zeros(N_OPS, np.int32)
ARITY[UNARY_FIRST:BINARY_FIRST] = 1
ARITY[BINARY_FIRST:] = 2

# Terminal sets as opcode lists. The open-loop set (eq. 6) is a prefix of the closed-loop set
# (eq. 7), so a traced ``sensors`` flag only changes how many entries are drawn from.
TERMINALS_OPEN_LOOP: tuple[int, ...] = (
    tuple(range(IN_FIRST, IN_FIRST + N_OPEN_LOOP_INPUTS))
    + tuple(range(ANGLE_FIRST, ZERO))
    + (ZERO, ERC)
)
TERMINALS_CLOSED_LOOP: tuple[int, ...] = TERMINALS_OPEN_LOOP + tuple(
    range(IN_FIRST + N_OPEN_LOOP_INPUTS, IN_FIRST + N_INPUTS)
)
SENSOR_OPS: tuple[int, ...] = tuple(range(IN_FIRST + N_OPEN_LOOP_INPUTS, IN_FIRST + N_INPUTS))


# ---- configuration -------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GPConfig:
    """Static GP configuration (hashable; registered as a leafless pytree, so it can be passed
    to jit as a static argument or through vmap/jit as an ordinary argument).

    Defaults follow table 1 of the paper where it gives a value; the rest are our choices and are
    documented in mjxgp/gp/README.md.
    """

    length: int = dataclasses.field(
        default=128,
        metadata={"help": "L: tokens per program; 64 bound evolved programs (issue 10)"},
    )
    max_depth: int = dataclasses.field(
        default=25, metadata={"help": "largest tree depth; a lone terminal has depth 1 (table 1)"}
    )
    stack_size: int | None = dataclasses.field(
        default=None,
        metadata={"help": "interpreter stack slots; none: min(max_depth + 1, (length + 1) // 2)"},
    )
    tournament_size: int = dataclasses.field(
        default=10, metadata={"help": "individuals per selection tournament (table 1)"}
    )
    p_crossover: float = dataclasses.field(
        default=0.8, metadata={"help": "probability of crossover, per offspring (table 1)"}
    )
    p_mutation: float = dataclasses.field(
        default=0.3, metadata={"help": "probability of subtree mutation, per offspring (table 1)"}
    )
    init_depth_min: int = dataclasses.field(
        default=2, metadata={"help": "smallest depth of ramped half-and-half initial trees"}
    )
    init_depth_max: int = dataclasses.field(
        default=6, metadata={"help": "largest depth of ramped half-and-half initial trees"}
    )
    erc_min: float = dataclasses.field(
        default=-60.0, metadata={"help": "smallest ephemeral random constant (eq. 6)"}
    )
    erc_max: float = dataclasses.field(
        default=60.0, metadata={"help": "largest ephemeral random constant (eq. 6)"}
    )
    elitism: int = dataclasses.field(
        default=1, metadata={"help": "best individuals copied unchanged (the paper does not say)"}
    )
    copies_share_evaluation: bool = dataclasses.field(
        default=True,
        metadata={
            "help": "an exact copy of an earlier individual of its generation (an elite among "
            "them) takes that one's evaluation: re-simulated in another batch slot it would "
            "score differently by float round-off alone"
        },
    )
    p_internal: float = dataclasses.field(
        default=0.9, metadata={"help": "crossover point bias to function nodes (Koza's 90/10)"}
    )
    mutation_max_depth: int = dataclasses.field(
        default=4, metadata={"help": "depth of the subtree grown by subtree mutation"}
    )
    operator_attempts: int = dataclasses.field(
        default=8,
        metadata={"help": "point pairs tried before an operator falls back to the parent"},
    )
    p_point_mutation: float = dataclasses.field(
        default=0.0,
        metadata={
            "help": "per offspring: perturb the ERCs of one program (0: off, as in the paper)"
        },
    )
    point_mutation_width: float = dataclasses.field(
        default=1.0,
        metadata={"help": "point mutation: ERC += uniform(-w, w), then clipped to the ERC range"},
    )
    unroll: int = dataclasses.field(
        default=1, metadata={"help": "lax.scan unroll factor of the interpreter (speed only)"}
    )
    dispatch: Literal["select", "switch"] = dataclasses.field(
        default="select",
        metadata={"help": "interpreter's opcode dispatch: jnp.select or lax.switch (speed only)"},
    )

    def __post_init__(self) -> None:
        # each message starts with the field's name: mjxgp.config prefixes it with "gp."
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"{name} must be {rule}, got {getattr(self, name)!r}")

        for name in ("length", "max_depth", "tournament_size", "mutation_max_depth"):
            need(getattr(self, name) >= 1, name, ">= 1")
        need(self.operator_attempts >= 1, "operator_attempts", ">= 1 (point pairs to try)")
        need(self.unroll >= 1, "unroll", ">= 1 (a lax.scan unroll factor)")
        need(self.elitism >= 0, "elitism", ">= 0")
        need(self.stack_size is None or self.stack_size >= 1, "stack_size", ">= 1 (or none)")
        need(self.init_depth_min >= 1, "init_depth_min", ">= 1")
        need(
            self.init_depth_min <= self.init_depth_max,
            "init_depth_min",
            f"<= gp.init_depth_max={self.init_depth_max}",
        )
        need(
            self.init_depth_max <= self.max_depth,
            "init_depth_max",
            f"<= gp.max_depth={self.max_depth}",
        )
        need(self.dispatch in ("select", "switch"), "dispatch", "'select' or 'switch'")
        for name in ("erc_min", "erc_max"):
            need(math.isfinite(getattr(self, name)), name, "a finite number")
        need(self.erc_min < self.erc_max, "erc_min", f"< erc_max={self.erc_max}")
        for name in ("p_crossover", "p_mutation", "p_internal", "p_point_mutation"):
            need(0.0 <= getattr(self, name) <= 1.0, name, "in [0, 1]")
        w = self.point_mutation_width
        need(math.isfinite(w) and w > 0, "point_mutation_width", "a finite number > 0")

    @property
    def stack(self) -> int:
        """Interpreter stack slots. A tree of depth d never needs more than d slots, and L
        tokens never more than (L + 1) // 2."""
        if self.stack_size is not None:
            return self.stack_size
        return max(1, min(self.max_depth + 1, (self.length + 1) // 2))


jax.tree_util.register_static(GPConfig)


# ---- Programs pytree ----------------------------------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Programs:
    """A batch of postfix programs.

    ops:    int32[..., L]   opcodes (see OP_NAMES); PAD after the end
    consts: float32[..., L] ERC values (read only where ops == ERC)

    Population arrays have leading axes (individuals, 4, L).
    """

    ops: Any
    consts: Any

    @property
    def shape(self) -> tuple[int, ...]:
        """Leading (batch) shape, without the token axis."""
        return tuple(self.ops.shape[:-1])

    def __getitem__(self, idx: Any) -> Programs:
        return Programs(self.ops[idx], self.consts[idx])


def stack_programs(programs: list[Programs] | tuple[Programs, ...], axis: int = 0) -> Programs:
    """Stack Programs of equal shape along a new leading axis (numpy in, numpy out)."""
    lib = jnp if any(isinstance(p.ops, jax.Array) for p in programs) else np
    return Programs(
        lib.stack([p.ops for p in programs], axis=axis),
        lib.stack([p.consts for p in programs], axis=axis),
    )


def concat_programs(programs: list[Programs] | tuple[Programs, ...], axis: int = 0) -> Programs:
    """Concatenate Programs along an existing leading axis."""
    lib = jnp if any(isinstance(p.ops, jax.Array) for p in programs) else np
    return Programs(
        lib.concatenate([p.ops for p in programs], axis=axis),
        lib.concatenate([p.consts for p in programs], axis=axis),
    )


def empty_programs(shape: tuple[int, ...], cfg: GPConfig) -> Programs:
    """All-PAD programs of leading shape ``shape`` (numpy)."""
    return Programs(
        np.zeros((*shape, cfg.length), np.int32), np.zeros((*shape, cfg.length), np.float32)
    )
