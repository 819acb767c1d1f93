"""Readable programs: infix parser, infix printer and host-side validation.

Grammar (usual precedence, left-associative binary operators):
    expr    := term (('+' | '-') term)*
    term    := unary (('*' | '/') unary)*
    unary   := ('-' | '+') unary | primary
    primary := NUMBER | NAME | FUNC '(' expr ')' | '(' expr ')'
NAME is an input name (INPUT_NAMES) or ``pi``; FUNC is sin, cos, exp, sigmoid, step.

Encoding rules (so that parse(to_infix(p)) reproduces p token for token):
  * a number becomes an ERC token; the integer literal ``0`` becomes the ZERO opcode;
  * ``pi`` is the PI opcode; ``pi/k`` and ``-pi/k`` with k an *integer literal* in {2, 3, 4, 6},
    and ``-pi``, become the angle-constant opcodes (``pi/2.0`` stays a division by an ERC);
  * ``-number`` folds into a negative ERC; any other ``-x`` becomes ``0 - x``.
The printer writes ERCs with the shortest float32 repr (always with '.' or 'e'), angle constants
as ``pi/2`` etc., and parenthesises by precedence (a right operand of equal
precedence is always parenthesised, since float + and * are not associative).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .tokens import (
    ADD,
    ANGLE_FIRST,
    ANGLE_NAMES,
    ARITY,
    BINARY_FIRST,
    COS,
    DIV,
    ERC,
    EXP,
    IN_FIRST,
    INPUT_NAMES,
    MUL,
    N_OPEN_LOOP_INPUTS,
    N_OPS,
    N_PROGRAMS,
    OP_NAMES,
    PAD,
    SIGMOID,
    SIN,
    STEP,
    SUB,
    UNARY_FIRST,
    ZERO,
    GPConfig,
    Programs,
)

_FUNCS = {"sin": SIN, "cos": COS, "exp": EXP, "sigmoid": SIGMOID, "step": STEP}
_BINOPS = {"+": ADD, "-": SUB, "*": MUL, "/": DIV}
_ANGLE_OP = {name: ANGLE_FIRST + i for i, name in enumerate(ANGLE_NAMES)}
_PI = _ANGLE_OP["pi"]
_NEG_PI = _ANGLE_OP["-pi"]
_TOKEN_RE = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_]\w*)|(?P<op>[-+*/()]))"
)


@dataclass(frozen=True)
class _Node:
    op: int
    kids: tuple[_Node, ...] = ()
    value: float = 0.0
    int_literal: int | None = None  # set for numbers written as integers (no '.', no exponent)


class _Parser:
    def __init__(self, text: str, sensors: bool) -> None:
        self.text = text
        self.sensors = sensors
        self.toks: list[tuple[str, str, int]] = []  # (kind, text, position)
        pos = 0
        while pos < len(text):
            if text[pos:].strip() == "":
                break
            m = _TOKEN_RE.match(text, pos)
            if m is None or m.end() == pos:
                bad = pos + len(text[pos:]) - len(text[pos:].lstrip())
                raise ValueError(f"unexpected character {text[bad]!r} at position {bad}")
            kind = m.lastgroup
            self.toks.append((kind, m.group(kind), m.start(kind)))
            pos = m.end()
        self.toks.append(("end", "", len(text)))
        self.i = 0

    def peek(self) -> tuple[str, str, int]:
        return self.toks[self.i]

    def take(self) -> tuple[str, str, int]:
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def expect(self, s: str) -> None:
        kind, t, pos = self.take()
        if t != s or kind != "op":
            found = "end of text" if kind == "end" else repr(t)
            raise ValueError(f"expected {s!r} at position {pos}, found {found}")

    def parse(self) -> _Node:
        if self.peek()[0] == "end":
            raise ValueError("empty expression at position 0")
        node = self.expr()
        kind, t, pos = self.peek()
        if kind != "end":
            raise ValueError(f"unexpected {t!r} at position {pos}")
        return node

    def expr(self) -> _Node:
        node = self.term()
        while self.peek()[1] in ("+", "-") and self.peek()[0] == "op":
            op = _BINOPS[self.take()[1]]
            node = _Node(op, (node, self.term()))
        return node

    def term(self) -> _Node:
        node = self.unary()
        while self.peek()[1] in ("*", "/") and self.peek()[0] == "op":
            op = _BINOPS[self.take()[1]]
            node = _fold(_Node(op, (node, self.unary())))
        return node

    def unary(self) -> _Node:
        kind, t, _ = self.peek()
        if kind == "op" and t in ("-", "+"):
            self.take()
            inner = self.unary()
            if t == "+":
                return inner
            return _negate(inner)
        return self.primary()

    def primary(self) -> _Node:
        kind, t, pos = self.take()
        if kind == "num":
            is_int = re.fullmatch(r"\d+", t) is not None
            value = float(t)
            if not abs(value) <= float(np.finfo(np.float32).max):
                raise ValueError(f"number {t!r} at position {pos} overflows float32")
            if is_int and int(t) == 0:
                return _Node(ZERO)
            literal = int(t) if is_int else None
            return _Node(ERC, value=float(np.float32(value)), int_literal=literal)
        if kind == "name":
            if t in _FUNCS:
                nkind, nt, npos = self.peek()
                if nt != "(":
                    raise ValueError(f"function {t!r} at position {pos} needs '(' after it")
                self.take()
                arg = self.expr()
                self.expect(")")
                return _Node(_FUNCS[t], (arg,))
            if t == "pi":
                return _Node(_PI)
            if t in INPUT_NAMES:
                idx = INPUT_NAMES.index(t)
                if not self.sensors and idx >= N_OPEN_LOOP_INPUTS:
                    raise ValueError(
                        f"sensor input {t!r} at position {pos} is not allowed without sensors"
                    )
                return _Node(IN_FIRST + idx)
            raise ValueError(f"unknown name {t!r} at position {pos}")
        if kind == "op" and t == "(":
            node = self.expr()
            self.expect(")")
            return node
        found = "end of text" if kind == "end" else repr(t)
        raise ValueError(
            f"expected a number, name, function or '(' at position {pos}, found {found}"
        )


def _negate(node: _Node) -> _Node:
    if node.op == ERC:
        return _Node(ERC, value=-node.value)
    if node.op == ZERO:
        return node
    if node.op == _PI:
        return _Node(_NEG_PI)
    name = OP_NAMES[node.op]
    if name in _ANGLE_OP and not name.startswith("-"):
        return _Node(_ANGLE_OP["-" + name])
    return _Node(SUB, (_Node(ZERO), node))


def _fold(node: _Node) -> _Node:
    """pi / k, -pi / k (k an integer literal 2, 3, 4 or 6) -> angle-constant opcode."""
    if node.op == DIV:
        num, den = node.kids
        if den.op == ERC and den.int_literal in (2, 3, 4, 6) and num.op in (_PI, _NEG_PI):
            sign = "-" if num.op == _NEG_PI else ""
            return _Node(_ANGLE_OP[f"{sign}pi/{den.int_literal}"])
    return node


def _emit(node: _Node, ops: list[int], consts: list[float]) -> int:
    """Postfix emission; returns the depth of the subtree."""
    d = max((_emit(k, ops, consts) for k in node.kids), default=0)
    ops.append(node.op)
    consts.append(node.value if node.op == ERC else 0.0)
    return d + 1


def parse(text: str, cfg: GPConfig, sensors: bool = True) -> Programs:
    """Parse an infix expression into one program (numpy ops int32[L], consts float32[L]).

    Raises ValueError naming the position and problem for bad text, and when the program is
    longer than cfg.length or deeper than cfg.max_depth. ``sensors=False`` rejects the sensor
    inputs (controller 1).
    """
    node = _Parser(text, sensors).parse()
    ops: list[int] = []
    consts: list[float] = []
    depth = _emit(node, ops, consts)
    if len(ops) > cfg.length:
        raise ValueError(f"program has {len(ops)} tokens, more than L={cfg.length}: {text!r}")
    if depth > cfg.max_depth:
        raise ValueError(f"program depth {depth} exceeds max_depth={cfg.max_depth}: {text!r}")
    out_ops = np.full(cfg.length, PAD, np.int32)
    out_c = np.zeros(cfg.length, np.float32)
    out_ops[: len(ops)] = ops
    out_c[: len(ops)] = consts
    return Programs(out_ops, out_c)


def parse_individual(texts: Sequence[str], cfg: GPConfig, sensors: bool = True) -> Programs:
    """Four expressions (PROGRAM_NAMES order) -> Programs [4, L] (numpy)."""
    if isinstance(texts, str) or len(texts) != N_PROGRAMS:
        raise ValueError(f"an individual needs {N_PROGRAMS} expressions, got {texts!r}")
    progs = []
    for j, t in enumerate(texts):
        try:
            progs.append(parse(t, cfg, sensors))
        except ValueError as e:
            raise ValueError(f"program {j}: {e}") from None
    return Programs(np.stack([p.ops for p in progs]), np.stack([p.consts for p in progs]))


def parse_population(
    individuals: Sequence[Sequence[str]], cfg: GPConfig, sensors: bool = True
) -> Programs:
    """Several individuals (each 4 expressions) -> Programs [n, 4, L] (numpy), e.g. seeds."""
    progs = []
    for i, texts in enumerate(individuals):
        try:
            progs.append(parse_individual(texts, cfg, sensors))
        except ValueError as e:
            raise ValueError(f"individual {i}: {e}") from None
    return Programs(np.stack([p.ops for p in progs]), np.stack([p.consts for p in progs]))


# ---- printing ------------------------------------------------------------------------------
def _fmt_const(c: float) -> str:
    s = str(np.float32(c))  # shortest repr that round-trips to the same float32
    if not any(ch in s for ch in ".eE"):
        s += ".0"
    return s


_PREC = {ADD: 1, SUB: 1, MUL: 2, DIV: 2}


def to_infix(program: Programs) -> str:
    """One program ([L], numpy or jax) -> infix text with parse(to_infix(p)) == p."""
    ops = np.asarray(program.ops)
    consts = np.asarray(program.consts)
    if ops.ndim != 1:
        raise ValueError(f"to_infix takes one program [L], got shape {ops.shape}")
    stack: list[tuple[str, int]] = []  # (text, precedence); 3 = atom
    for i, (op, c) in enumerate(zip(ops.tolist(), consts.tolist(), strict=True)):
        if op == PAD:
            break
        if not 0 <= op < N_OPS:
            raise ValueError(f"token {i}: opcode {op} out of range")
        arity = int(ARITY[op])
        if len(stack) < arity:
            raise ValueError(f"token {i}: {OP_NAMES[op]!r} needs {arity} operands (underflow)")
        # a negative number or an angle constant such as -pi/2 re-parses as one token only where
        # a product/quotient could stand, so it gets precedence 2
        if op == ERC:
            s = _fmt_const(c)
            stack.append((s, 2 if s.startswith("-") else 3))
        elif op == ZERO or IN_FIRST <= op < ANGLE_FIRST or op == _PI:
            stack.append((OP_NAMES[op], 3))
        elif op < UNARY_FIRST:  # other angle constants
            stack.append((OP_NAMES[op], 2))
        elif op < BINARY_FIRST:
            a, _ = stack.pop()
            stack.append((f"{OP_NAMES[op]}({a})", 3))
        else:
            (b, pb), (a, pa) = stack.pop(), stack.pop()
            p = _PREC[op]
            left = f"({a})" if pa < p else a
            right = f"({b})" if pb <= p else b
            stack.append((f"{left} {OP_NAMES[op]} {right}", p))
    if len(stack) != 1:
        raise ValueError(f"program leaves {len(stack)} values on the stack, expected 1")
    return stack[0][0]


# ---- host-side validation --------------------------------------------------------------------
def validate(programs: Programs, cfg: GPConfig | None = None) -> None:
    """Check programs ([..., L], numpy or jax) and raise ValueError naming the first faulty
    program (its index) and the fault: opcode range, padding after the end, empty program,
    stack underflow / not exactly one result, depth > max_depth, length > L, non-finite
    constants. Host code (numpy), vectorised over programs, looped over the L tokens."""
    cfg = cfg or GPConfig()
    ops = np.asarray(programs.ops)
    consts = np.asarray(programs.consts)
    if ops.shape != consts.shape:
        raise ValueError(f"ops shape {ops.shape} != consts shape {consts.shape}")
    if ops.shape[-1] != cfg.length:
        raise ValueError(f"programs have length {ops.shape[-1]}, config says L={cfg.length}")
    lead = ops.shape[:-1]
    flat = ops.reshape(-1, cfg.length).astype(np.int64)
    fc = consts.reshape(-1, cfg.length)
    N, L = flat.shape

    def fail(mask: np.ndarray, what: str) -> None:
        bad = np.flatnonzero(mask)
        if bad.size:
            idx = np.unravel_index(bad[0], lead) if lead else ()
            raise ValueError(f"program {tuple(int(i) for i in idx)}: {what}")

    fail(((flat < 0) | (flat >= N_OPS)).any(-1), "opcode out of range")
    n = np.cumprod(flat != PAD, axis=-1).sum(-1)
    in_prog = np.arange(L)[None, :] < n[:, None]
    fail(((~in_prog) & (flat != PAD)).any(-1), "non-PAD token after the end (PAD)")
    fail(n == 0, "empty program")
    fail((~np.isfinite(fc)).any(-1), "non-finite constant")
    # stack of subtree heights, simulated token by token for all programs at once
    heights = np.zeros((N, L + 1), np.int64)
    sp = np.zeros(N, np.int64)
    rows = np.arange(N)
    arity = ARITY[np.clip(flat, 0, N_OPS - 1)]
    for t in range(L):
        live = in_prog[:, t]
        k = np.where(live, arity[:, t], 0)
        fail(live & (sp < k), f"stack underflow at token {t}")
        h1 = heights[rows, np.maximum(sp - 1, 0)]
        h2 = heights[rows, np.maximum(sp - 2, 0)]
        new_h = np.where(k == 0, 1, np.where(k == 1, h1 + 1, np.maximum(h1, h2) + 1))
        sp = sp - k + live
        top = np.maximum(sp - 1, 0)
        heights[rows, top] = np.where(live, new_h, heights[rows, top])
    fail(sp != 1, "does not leave exactly one value on the stack")
    depth = heights[:, 0]
    fail(depth > cfg.max_depth, f"depth exceeds max_depth={cfg.max_depth}")
