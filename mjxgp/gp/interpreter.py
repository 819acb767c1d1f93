"""Interpreters for postfix programs, written for vmap/jit: a stack machine (``evaluate``,
``evaluate_batch``) and a faster register form (``lower`` once per generation, then
``evaluate_lowered`` every control step). Both give bit-identical results on valid programs.

The stack is kept top-first in a fixed array ``S[..., D]`` (``S[0]`` is the top). A push is a
static shift right, a binary op a static shift left: no dynamic indexing, so under vmap every
step is plain elementwise work over the batch (no gathers/scatters). Terminal values of all L
tokens are computed before the scan, outside the sequential part.

Protected semantics (total: never raises, may return inf/nan which callers flag):
  div(a, b) = 1            if |b| < 1e-6, else a / b   (Koza's protection gives 1 at b = 0;
                                            the threshold is ours: the paper does not give
                                            one, Open BEAGLE's stock division uses 1e-3)
  exp(x)    = exp(min(x, 80))              (exp(80) ~ 5.5e34 < float32 max; products can still
                                            overflow to inf)
  sigmoid(x) = 2 / (1 + exp(-5x)) - 1 = tanh(2.5 x)   (eq. 4; tanh form never overflows)
  step(x)   = sign(x), step(0) = 0          (eq. 5; step(nan) = nan)
Invalid programs (stack underflow) read zeros from the empty slots; they do not crash.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .tokens import (
    ADD,
    ANGLE_VALUES,
    BINARY_FIRST,
    COS,
    DIV,
    ERC,
    EXP,
    MUL,
    N_INPUTS,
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
from .tree import tree_info

DIV_EPS = 1e-6
EXP_MAX = 80.0

_DEFAULT_CFG = GPConfig()
# Constant terminal values indexed by opcode - ANGLE_FIRST (angles then 0).
_CONST_TABLE = np.asarray((*ANGLE_VALUES, 0.0), np.float32)


def protected_div(a: jax.Array, b: jax.Array) -> jax.Array:
    """a / b, or 1 where |b| < 1e-6."""
    small = jnp.abs(b) < DIV_EPS
    return jnp.where(small, jnp.ones_like(a), a / jnp.where(small, jnp.ones_like(b), b))


def protected_exp(x: jax.Array) -> jax.Array:
    """exp(min(x, 80))."""
    return jnp.exp(jnp.minimum(x, EXP_MAX))


def sigmoid(x: jax.Array) -> jax.Array:
    """Eq. 4, 2/(1+exp(-5x)) - 1, computed as tanh(2.5x)."""
    return jnp.tanh(2.5 * x)


def _terminal_values(ops: jax.Array, consts: jax.Array, inputs: jax.Array) -> jax.Array:
    """Value pushed by each token if it is a terminal. ops/consts [..., L], inputs [..., 11]."""
    table = jnp.concatenate(
        [
            jnp.zeros((*inputs.shape[:-1], 1), inputs.dtype),  # PAD (unused)
            inputs,
            jnp.broadcast_to(jnp.asarray(_CONST_TABLE), (*inputs.shape[:-1], len(_CONST_TABLE))),
        ],
        axis=-1,
    )  # [..., 23], index = opcode for opcode <= ZERO
    idx = jnp.clip(ops, 0, ZERO)
    from_table = jnp.take_along_axis(table, idx, axis=-1)
    return jnp.where(ops == ERC, consts, from_table)


def _unary_select(op: jax.Array, a: jax.Array) -> jax.Array:
    return jnp.select(
        [op == SIN, op == COS, op == EXP, op == SIGMOID],
        [jnp.sin(a), jnp.cos(a), protected_exp(a), sigmoid(a)],
        jnp.sign(a),  # STEP
    )


def _binary_select(op: jax.Array, b: jax.Array, a: jax.Array) -> jax.Array:
    # b is the left operand (pushed first), a the right (top of stack).
    return jnp.select(
        [op == ADD, op == SUB, op == MUL],
        [b + a, b - a, b * a],
        protected_div(b, a),  # DIV
    )


_UNARY_FNS = (jnp.sin, jnp.cos, protected_exp, sigmoid, jnp.sign)
_BINARY_FNS = (
    lambda b, a: b + a,
    lambda b, a: b - a,
    lambda b, a: b * a,
    protected_div,
)


def _unary_switch(op: jax.Array, a: jax.Array) -> jax.Array:
    idx = jnp.clip(op - SIN, 0, STEP - SIN)
    if op.ndim == 0:
        return jax.lax.switch(idx, _UNARY_FNS, a)
    return jax.vmap(lambda i, x: jax.lax.switch(i, _UNARY_FNS, x))(idx.ravel(), a.ravel()).reshape(
        a.shape
    )


def _binary_switch(op: jax.Array, b: jax.Array, a: jax.Array) -> jax.Array:
    idx = jnp.clip(op - ADD, 0, DIV - ADD)
    if op.ndim == 0:
        return jax.lax.switch(idx, _BINARY_FNS, b, a)
    return jax.vmap(lambda i, y, x: jax.lax.switch(i, _BINARY_FNS, y, x))(
        idx.ravel(), b.ravel(), a.ravel()
    ).reshape(a.shape)


def _run(
    ops: jax.Array, consts: jax.Array, inputs: jax.Array, stack: int, unroll: int, dispatch: str
) -> jax.Array:
    """Batched core: ops/consts [..., L], inputs [..., 11] with equal leading shapes -> [...]."""
    batch = ops.shape[:-1]
    tval = _terminal_values(ops, consts, inputs.astype(jnp.float32))
    is_term = (ops > PAD) & (ops < UNARY_FIRST)
    is_un = (ops >= UNARY_FIRST) & (ops < BINARY_FIRST)
    is_bin = ops >= BINARY_FIRST
    # scan runs over the token axis, so move it first.
    xs = tuple(jnp.moveaxis(x, -1, 0) for x in (ops, tval, is_term, is_un, is_bin))
    unary = _unary_select if dispatch == "select" else _unary_switch
    binary = _binary_select if dispatch == "select" else _binary_switch
    zero = jnp.zeros((*batch, 1), jnp.float32)

    def step(s, x):
        op, tv, t, u, b = x
        top, sec = s[..., 0], s[..., 1] if stack > 1 else zero[..., 0]
        s_push = jnp.concatenate([tv[..., None], s[..., :-1]], axis=-1)
        s_un = jnp.concatenate([unary(op, top)[..., None], s[..., 1:]], axis=-1)
        s_bin = jnp.concatenate([binary(op, sec, top)[..., None], s[..., 2:], zero], axis=-1)
        s_bin = s_bin[..., :stack]
        s = jnp.where(t[..., None], s_push, jnp.where(u[..., None], s_un, s))
        s = jnp.where(b[..., None], s_bin, s)
        return s, None

    s0 = jnp.zeros((*batch, stack), jnp.float32)
    s, _ = jax.lax.scan(step, s0, xs, unroll=unroll)
    return s[..., 0]


def evaluate(programs: Programs, inputs: jax.Array, cfg: GPConfig = _DEFAULT_CFG) -> jax.Array:
    """Evaluate ONE program.

    programs: Programs with ops int32[L], consts float32[L]
    inputs:   float32[11] in INPUT_NAMES order
    returns:  float32 scalar (possibly inf/nan; never raises)

    jit- and vmap-friendly; ``cfg`` supplies stack size, unroll and dispatch (static).
    """
    return _run(
        jnp.asarray(programs.ops, jnp.int32),
        jnp.asarray(programs.consts, jnp.float32),
        jnp.asarray(inputs, jnp.float32),
        cfg.stack,
        cfg.unroll,
        cfg.dispatch,
    )


@partial(jax.jit, static_argnames=("cfg",))
def evaluate_batch(
    programs: Programs, inputs: jax.Array, cfg: GPConfig = _DEFAULT_CFG
) -> jax.Array:
    """Evaluate programs ops/consts [..., L] on inputs [..., 11] -> float32[...].

    Leading axes broadcast against each other (numpy rules), e.g. programs [P, 4, 1, L] with
    inputs [2, 11] (two legs) gives [P, 4, 2].
    """
    ops = jnp.asarray(programs.ops, jnp.int32)
    consts = jnp.asarray(programs.consts, jnp.float32)
    inputs = jnp.asarray(inputs, jnp.float32)
    if inputs.shape[-1] != N_INPUTS:
        raise ValueError(f"inputs must end in an axis of {N_INPUTS}, got {inputs.shape}")
    lead = jnp.broadcast_shapes(ops.shape[:-1], inputs.shape[:-1])
    ops = jnp.broadcast_to(ops, (*lead, ops.shape[-1]))
    consts = jnp.broadcast_to(consts, (*lead, consts.shape[-1]))
    inputs = jnp.broadcast_to(inputs, (*lead, N_INPUTS))
    return _run(ops, consts, inputs, cfg.stack, cfg.unroll, cfg.dispatch)


# ---- lowered (register) form: the fast path for the physics loop ----------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Lowered:
    """Programs with each token's left-operand source precomputed (``lower``).

    ops: int32[..., L], consts: float32[..., L], left: int32[..., L] where left[i] is the token
    whose value is the left operand of a binary token i (the root of the subtree before the
    right operand's subtree). Only meaningful for valid programs.
    """

    ops: Any
    consts: Any
    left: Any


@jax.jit
def lower(programs: Programs) -> Lowered:
    """Precompute operand sources once per generation (O(L^2) per program, no loop), so that
    ``evaluate_lowered`` needs no stack: each step reads its left operand by one gather from
    the buffer of token values and writes one row. ~2x faster than the stack machine on CPU."""
    ops = jnp.asarray(programs.ops, jnp.int32)
    start = tree_info(ops).start
    prev_start = jnp.concatenate([jnp.zeros_like(start[..., :1]), start[..., :-1]], axis=-1)
    left = jnp.clip(prev_start - 1, 0, ops.shape[-1] - 1).astype(jnp.int32)
    return Lowered(ops, jnp.asarray(programs.consts, jnp.float32), left)


@partial(jax.jit, static_argnames=("cfg",))
def evaluate_lowered(
    lowered: Lowered, inputs: jax.Array, cfg: GPConfig = _DEFAULT_CFG
) -> jax.Array:
    """Evaluate lowered programs [..., L] on inputs [..., 11] -> float32[...] (leading axes
    broadcast as in ``evaluate_batch``). Same semantics and bit-identical results as the stack
    machine for valid programs; invalid programs give garbage, never an exception."""
    inputs = jnp.asarray(inputs, jnp.float32)
    L = lowered.ops.shape[-1]
    lead = jnp.broadcast_shapes(lowered.ops.shape[:-1], inputs.shape[:-1])
    ops, consts, left = (jnp.broadcast_to(v, (*lead, L)) for v in dataclasses.astuple(lowered))
    inputs = jnp.broadcast_to(inputs, (*lead, N_INPUTS))
    n = math.prod(lead)
    ops, consts, left = (v.reshape(n, L) for v in (ops, consts, left))
    tval = _terminal_values(ops, consts, inputs.reshape(n, N_INPUTS))
    is_term = (ops > PAD) & (ops < UNARY_FIRST)
    is_un = (ops >= UNARY_FIRST) & (ops < BINARY_FIRST)
    is_bin = ops >= BINARY_FIRST
    xs = tuple(v.T for v in (ops, tval, is_term, is_un, is_bin, left))
    unary = _unary_select if cfg.dispatch == "select" else _unary_switch
    binary = _binary_select if cfg.dispatch == "select" else _binary_switch
    lanes = jnp.arange(n)

    def step(carry, x):
        top, values, i = carry  # values[j] = value produced by token j, [L, n]
        op, tv, t, u, b, ls = x
        new = jnp.where(t, tv, jnp.where(u, unary(op, top), top))
        new = jnp.where(b, binary(op, values[ls, lanes], top), new)
        values = jax.lax.dynamic_update_index_in_dim(values, new, i, 0)
        return (new, values, i + 1), None

    init = (jnp.zeros(n, jnp.float32), jnp.zeros((L, n), jnp.float32), jnp.int32(0))
    (top, _, _), _ = jax.lax.scan(step, init, xs, unroll=cfg.unroll)
    return top.reshape(lead)
