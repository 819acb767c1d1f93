"""Vectorised tree structure of postfix programs and the fixed-size random tree builder.

Structure (all batched over leading axes, O(L^2) masks, no loops over tokens):
  length  n:        tokens before the first PAD
  start[i]:         first token of the subtree that ends at token i (postfix: a subtree is a
                    contiguous run ending at its root). With P[j] = sum_{m<j} (1 - arity[m]), the
                    subtree of i is [s, i] for the largest s <= i with P[s] = P[i+1] - 1.
  depth[i]:         1 + number of proper ancestors of i (root depth 1)
  height[i]:        depth of the subtree rooted at i (a leaf has height 1)
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .tokens import (
    ARITY,
    ERC,
    N_FUNCTIONS,
    PAD,
    TERMINALS_CLOSED_LOOP,
    TERMINALS_OPEN_LOOP,
    UNARY_FIRST,
    GPConfig,
    Programs,
)

_TERMINAL_TABLE = np.asarray(TERMINALS_CLOSED_LOOP, np.int32)
_FUNCTION_TABLE = np.arange(UNARY_FIRST, UNARY_FIRST + N_FUNCTIONS, dtype=np.int32)
N_TERM_OPEN = len(TERMINALS_OPEN_LOOP)
N_TERM_CLOSED = len(TERMINALS_CLOSED_LOOP)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TreeInfo:
    """Per-token structure. Shapes: length [...]; the rest [..., L] (valid where in_prog)."""

    length: jax.Array
    in_prog: jax.Array
    arity: jax.Array
    start: jax.Array
    depth: jax.Array
    height: jax.Array

    @property
    def tree_depth(self) -> jax.Array:
        return jnp.max(jnp.where(self.in_prog, self.depth, 0), axis=-1)


def tree_info(ops: jax.Array) -> TreeInfo:
    """Structure of postfix programs ops int32[..., L] (meaningful for valid programs)."""
    L = ops.shape[-1]
    pos = jnp.arange(L)
    n = jnp.sum(jnp.cumprod(ops != PAD, axis=-1), axis=-1)
    in_prog = pos < n[..., None]
    arity = jnp.where(in_prog, jnp.asarray(ARITY)[jnp.clip(ops, 0, len(ARITY) - 1)], 0)
    w = jnp.where(in_prog, 1 - arity, 0)
    P = jnp.concatenate([jnp.zeros((*ops.shape[:-1], 1), w.dtype), jnp.cumsum(w, -1)], -1)
    # mask[i, j]: j <= i and P[j] == P[i+1] - 1
    target = P[..., 1:, None] - 1  # [..., L(i), 1]
    cand = (P[..., None, :L] == target) & (pos[None, :] <= pos[:, None])
    start = jnp.max(jnp.where(cand, pos[None, :], -1), axis=-1)
    # in_sub[k, i]: token i lies in the subtree rooted at k
    in_sub = (
        (start[..., :, None] <= pos[None, :])
        & (pos[None, :] <= pos[:, None])
        & in_prog[..., :, None]
        & in_prog[..., None, :]
    )
    depth = jnp.sum(in_sub, axis=-2).astype(jnp.int32)
    height = jnp.max(jnp.where(in_sub, depth[..., None, :], 0), axis=-1) - depth + 1
    return TreeInfo(n.astype(jnp.int32), in_prog, arity, start, depth, height.astype(jnp.int32))


# ---- randomness -------------------------------------------------------------------------
# Every random quantity is derived from raw uint32 threefry words with integer arithmetic, and
# each function draws all its words with ONE jax.random.bits call: each threefry call is a
# large unrolled kernel that costs XLA ~0.3 s of compile time on CPU, so a generation step with
# dozens of randint/split calls compiled several times slower.


def bits_int(bits: jax.Array, n: jax.Array | int) -> jax.Array:
    """Integers in [0, n) (n may be traced, n <= 2^24) from uint32 words: top 24 bits mod n
    (bias < n / 2^24, negligible for our n)."""
    return (bits >> 8).astype(jnp.int32) % jnp.maximum(jnp.asarray(n, jnp.int32), 1)


def bits_bernoulli(bits: jax.Array, p: float) -> jax.Array:
    """True with probability p: 24 random bits below an integer threshold."""
    return (bits >> 8).astype(jnp.int32) < int(round(p * 2**24))


def bits_grid_uniform(bits: jax.Array, lo: float, hi: float) -> jax.Array:
    """Uniform float32 in [lo, hi] on a grid of 2^-e with (hi - lo) 2^e <= 2^23: an integer
    times a power of two plus lo, so it is bit-identical on CPU and GPU (an exact product
    cannot round differently under a fused multiply-add)."""
    e = int(np.floor(np.log2(2.0**23 / (hi - lo))))
    steps = int(np.floor((hi - lo) * 2.0**e))
    k = bits_int(bits, steps + 1)
    return jnp.float32(lo) + k.astype(jnp.float32) * jnp.float32(2.0**-e)


def exact_uniform(key: jax.Array, shape: tuple[int, ...], lo: float, hi: float) -> jax.Array:
    """``bits_grid_uniform`` of fresh words: uniform float32 in [lo, hi], backend-exact."""
    return bits_grid_uniform(jax.random.bits(key, shape, jnp.uint32), lo, hi)


def bernoulli(key: jax.Array, p: float, shape: tuple[int, ...] = ()) -> jax.Array:
    """``bits_bernoulli`` of fresh words."""
    return bits_bernoulli(jax.random.bits(key, shape, jnp.uint32), p)


def tree_bits(cfg: GPConfig) -> tuple[int, ...]:
    """Shape of the uint32 words ``random_tree_from_bits`` consumes."""
    return (4, cfg.length)


def random_tree(
    key: jax.Array, depth: jax.Array, full: jax.Array, sensors: jax.Array, cfg: GPConfig
) -> Programs:
    """One random tree from a key; see ``random_tree_from_bits``."""
    bits = jax.random.bits(key, tree_bits(cfg), jnp.uint32)
    return random_tree_from_bits(bits, depth, full, sensors, cfg)


def random_tree_from_bits(
    bits: jax.Array, depth: jax.Array, full: jax.Array, sensors: jax.Array, cfg: GPConfig
) -> Programs:
    """Grow one random tree (postfix, [L]) with maximum depth ``depth`` (root depth 1; clipped
    to max(cfg.init_depth_max, cfg.mutation_max_depth)).

    full=True: every branch reaches ``depth`` (Koza's full); else grow: each non-root node below
    the depth limit is drawn uniformly from functions + terminals; the root of a grow tree of
    depth >= 2 is a function. Terminals are drawn uniformly from eq. 6 (sensors False) or eq. 7
    (sensors True). Functions are only placed while the tree can still be closed within L tokens.

    ``bits``: uint32[4, L] random words (``tree_bits(cfg)``). All arguments may be traced; vmap
    it for populations. The tree is generated in prefix order
    by a scan over L slots and then reversed: the reverse of a prefix string is the postfix
    string of the mirrored tree, which has the same distribution.
    """
    L = cfg.length
    # open argument slots never exceed the depth (one pending sibling per level), so the slot
    # stack is sized by the largest depth any caller uses, not by L
    max_d = max(cfg.init_depth_max, cfg.mutation_max_depth)
    depth = jnp.minimum(depth, max_d)
    n_term = jnp.where(sensors, N_TERM_CLOSED, N_TERM_OPEN)
    kind = (bits[0] >> 8).astype(jnp.int32)  # 24 bits: function vs terminal in grow
    func_choice = bits_int(bits[1], N_FUNCTIONS)
    term_choice = bits_int(bits[2], n_term)
    ercs = bits_grid_uniform(bits[3], cfg.erc_min, cfg.erc_max)
    # P(function) in grow = nF / (nF + nT): compare 24 bits against an integer threshold
    func_thresh = (N_FUNCTIONS * 2**24) // (N_FUNCTIONS + n_term)
    funcs = jnp.asarray(_FUNCTION_TABLE)
    terms = jnp.asarray(_TERMINAL_TABLE)
    arities = jnp.asarray(ARITY)

    def step(carry, x):
        slots, nopen, t = carry  # slots: depths of open argument slots, top-first
        kd, fc, tc = x
        d = slots[0]
        active = nopen > 0
        room = t + nopen + 2 <= L  # a binary node here can still be closed by terminals
        can_func = (d < depth) & room
        grow_func = (kd < func_thresh) | (d == 1)
        is_func = can_func & (full | grow_func)
        op = jnp.where(is_func, funcs[fc], terms[tc])
        op = jnp.where(active, op, PAD)
        k = jnp.where(active, arities[op], 0)
        popped = jnp.concatenate([slots[1:], jnp.zeros((1,), slots.dtype)])
        push1 = jnp.concatenate([jnp.full((1,), d + 1, slots.dtype), slots[1:]])
        push2 = jnp.concatenate([jnp.full((2,), d + 1, slots.dtype), slots[1:-1]])
        new_slots = jnp.where(k == 2, push2, jnp.where(k == 1, push1, popped))
        new_slots = jnp.where(active, new_slots, slots)
        nopen = jnp.where(active, nopen - 1 + k, 0)
        return (new_slots, nopen, t + 1), op

    slots0 = jnp.zeros((max_d + 1,), jnp.int32).at[0].set(1)
    _, prefix = jax.lax.scan(
        step, (slots0, jnp.int32(1), jnp.int32(0)), (kind, func_choice, term_choice)
    )
    consts = jnp.where(prefix == ERC, ercs, 0.0).astype(jnp.float32)
    n = jnp.sum(prefix != PAD)
    pos = jnp.arange(L)
    idx = jnp.where(pos < n, n - 1 - pos, pos)
    ops = jnp.where(pos < n, prefix[idx], PAD).astype(jnp.int32)
    consts = jnp.where(pos < n, consts[idx], 0.0)
    return Programs(ops, consts)


@partial(jax.jit, static_argnames=("cfg",))
def is_valid(programs: Programs, cfg: GPConfig) -> jax.Array:
    """Jittable validity mask over leading axes: opcode range, PAD only after the end, stack
    never underflows and ends with one value, depth <= max_depth, finite constants."""
    ops = jnp.asarray(programs.ops)
    consts = jnp.asarray(programs.consts)
    L = ops.shape[-1]
    ok = (ops.shape[-1] == cfg.length) & jnp.all((ops >= 0) & (ops < len(ARITY)), axis=-1)
    info = tree_info(ops)
    ok &= jnp.all(jnp.where(info.in_prog, True, ops == PAD), axis=-1)
    ok &= info.length >= 1
    w = jnp.where(info.in_prog, 1 - info.arity, 0)
    h_after = jnp.cumsum(w, axis=-1)
    h_before = h_after - w
    ok &= jnp.all(jnp.where(info.in_prog, h_before >= info.arity, True), axis=-1)
    last = jnp.take_along_axis(h_after, jnp.clip(info.length - 1, 0, L - 1)[..., None], -1)
    ok &= last[..., 0] == 1
    ok &= info.tree_depth <= cfg.max_depth
    ok &= jnp.all(jnp.isfinite(consts), axis=-1)
    return ok
