"""The jitted stack machine against a plain recursive float32 reference evaluator."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp import gp
from mjxgp.gp import tokens as T

CFG = gp.GPConfig(p_point_mutation=0.1)  # same as test_gp_operators: shared jit cache


def _decode(ops, consts):
    """Postfix -> nested tuples (op, const, children)."""
    stack = []
    for op, c in zip(ops.tolist(), consts.tolist(), strict=True):
        if op == T.PAD:
            break
        k = int(T.ARITY[op])
        kids = stack[len(stack) - k :] if k else []
        del stack[len(stack) - k :]
        stack.append((op, c, kids))
    assert len(stack) == 1
    return stack[0]


def _ref(node, x):
    """Recursive reference in numpy float32, following the documented protected semantics."""
    op, c, kids = node
    f32 = np.float32
    if T.IN_FIRST <= op < T.ANGLE_FIRST:
        return f32(x[op - T.IN_FIRST])
    if T.ANGLE_FIRST <= op < T.ZERO:
        return f32(T.ANGLE_VALUES[op - T.ANGLE_FIRST])
    if op == T.ZERO:
        return f32(0.0)
    if op == T.ERC:
        return f32(c)
    v = [_ref(k, x) for k in kids]
    if op == T.SIN:
        return np.sin(v[0])
    if op == T.COS:
        return np.cos(v[0])
    if op == T.EXP:
        return np.exp(min(v[0], f32(80.0)) if not np.isnan(v[0]) else v[0])
    if op == T.SIGMOID:  # eq. 4 literally, in float64
        return f32(2.0 / (1.0 + math.exp(min(-5.0 * float(v[0]), 700.0))) - 1.0)
    if op == T.STEP:
        return np.sign(v[0])
    a, b = v
    if op == T.ADD:
        return f32(a + b)
    if op == T.SUB:
        return f32(a - b)
    if op == T.MUL:
        return f32(a * b)
    if op == T.DIV:
        return f32(1.0) if abs(b) < 1e-6 else f32(a / b)
    raise AssertionError(op)


def reference(programs: gp.Programs, x: np.ndarray) -> np.ndarray:
    ops = np.asarray(programs.ops).reshape(-1, CFG.length)
    consts = np.asarray(programs.consts).reshape(-1, CFG.length)
    xs = np.broadcast_to(x, (ops.shape[0], T.N_INPUTS))
    with np.errstate(all="ignore"):
        out = [_ref(_decode(o, c), xi) for o, c, xi in zip(ops, consts, xs, strict=True)]
    return np.asarray(out, np.float32)


@pytest.fixture(scope="module")
def random_programs() -> gp.Programs:
    """~2000 random programs: ramped half-and-half (controller 2) plus offspring after a few
    length-rewarding generations (deeper, longer trees)."""
    pop = gp.init_population(jax.random.key(42), CFG, 32, True)
    parts = [pop]
    key = jax.random.key(7)
    for _ in range(12):
        key, k = jax.random.split(key)
        fit = jnp.sum(pop.ops != T.PAD, axis=(1, 2)).astype(jnp.float32)
        pop = gp.next_generation_jit(k, pop, fit, CFG, True)
        parts.append(pop)
    big = gp.concat_programs(parts)
    return gp.Programs(big.ops.reshape(-1, CFG.length), big.consts.reshape(-1, CFG.length))


def _close(got, want):
    got, want = np.asarray(got), np.asarray(want)
    fin_g, fin_w = np.isfinite(got), np.isfinite(want)
    close = np.isclose(got, want, rtol=1e-3, atol=1e-4) | (~fin_g & ~fin_w)
    return close, fin_g == fin_w


def test_random_programs_match_reference(random_programs):
    progs = random_programs
    n = progs.ops.shape[0]
    assert n >= 1500
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 2.0, (n, T.N_INPUTS)).astype(np.float32)
    got = np.asarray(gp.evaluate_batch(progs, x))
    want = reference(progs, x)
    close, flags = _close(got, want)
    # chaotic programs (sin of huge arguments, step near 0) amplify 1-ulp differences between
    # XLA's and numpy's float32 sin/exp; at L = 128 the evolved ones are long enough for ~1 %
    # of them to be so. Judge closeness where the reference itself is stable under a 2-ulp
    # change of the inputs, and require that to be nearly all programs.
    stable, _ = _close(want, reference(progs, x * np.float32(1 + 2**-22)))
    assert np.mean(stable) > 0.9, np.mean(stable)
    assert np.mean(close[stable]) > 0.998, np.mean(close[stable])
    assert np.mean(close) > 0.98, np.mean(close)
    assert np.mean(flags) > 0.998, np.mean(flags)


def test_overflow_flags_match_reference(random_programs):
    """Huge inputs make products overflow: the non-finite results must be the same ones."""
    progs = random_programs
    x = np.random.default_rng(5).normal(size=(progs.ops.shape[0], T.N_INPUTS)) * 1e20
    x = x.astype(np.float32)
    got = np.asarray(gp.evaluate_batch(progs, x, CFG))
    want = reference(progs, x)
    close, flags = _close(got, want)
    assert (~np.isfinite(want)).sum() > 50  # the case is really exercised
    assert np.mean(flags) > 0.998 and np.mean(close) > 0.99


def test_handcrafted_edge_cases():
    cases = {
        "exp(exp(exp(z)))": (None, "finite"),  # clipped exp: finite
        "exp(60) * exp(60)": (np.inf, None),  # product overflows -> inf, no exception
        "exp(60) * exp(60) - exp(60) * exp(60)": (np.nan, None),
        "phi / 0": (1.0, None),  # protected division
        "phi / (z - z)": (1.0, None),
        "1.0 / 1e-7": (1.0, None),
        "1.0 / 2e-6": (5e5, None),
        "step(0)": (0.0, None),
        "step(-3.0)": (-1.0, None),
        "sigmoid(0)": (0.0, None),
        "sigmoid(1000.0)": (1.0, None),
        "sigmoid(-1000.0)": (-1.0, None),
        "sin(pi/2) + cos(-pi)": (0.0, None),
        "-pi/6 - -pi/6": (0.0, None),
        "phi - phidot * z": (1.0 - 2.0 * 3.0, None),
        "t_own + t_other": (21.0, None),
    }
    x = np.arange(1, 12, dtype=np.float32)
    progs = gp.stack_programs([gp.parse(t, CFG) for t in cases])
    got = np.asarray(gp.evaluate_batch(progs, x))
    want = reference(progs, x)
    for (text, (expected, kind)), g, w in zip(cases.items(), got, want, strict=True):
        if kind == "finite":
            assert np.isfinite(g), text
        elif np.isnan(expected):
            assert np.isnan(g), text
        else:
            assert g == pytest.approx(expected, rel=1e-5, abs=1e-6), text
        assert np.isclose(g, w, rtol=1e-5, atol=1e-6, equal_nan=True), text


def test_deep_trees():
    chain = "z"
    for _ in range(24):
        chain = f"sin({chain})"
    left = "phi"
    for i in range(24):  # left-deep: depth 25 with a stack of 2
        left = f"({left}) {'+-*/'[i % 4]} {i + 1}.5"
    right = "phi"
    for i in range(12):  # right-deep: needs 13 stack slots
        right = f"{i + 1}.25 {'+-*/'[i % 4]} ({right})"
    texts = [chain, left, right]
    progs = gp.stack_programs([gp.parse(t, CFG) for t in texts])
    gp.validate(progs, CFG)
    x = np.linspace(-1, 1, 11).astype(np.float32)
    got = np.asarray(gp.evaluate_batch(progs, x))
    want = reference(progs, x)
    np.testing.assert_allclose(got, want, rtol=1e-4)


@pytest.mark.parametrize(
    "cfg",
    [
        gp.GPConfig(dispatch="switch"),
        gp.GPConfig(unroll=8),
        gp.GPConfig(stack_size=32),
    ],
    ids=["switch", "unroll8", "stack32"],
)
def test_variants_agree(random_programs, cfg):
    progs = random_programs[:512]
    x = np.random.default_rng(1).normal(size=(512, T.N_INPUTS)).astype(np.float32)
    base = np.asarray(gp.evaluate_batch(progs, x, CFG))
    other = np.asarray(gp.evaluate_batch(progs, x, cfg))
    np.testing.assert_array_equal(np.isfinite(base), np.isfinite(other))
    fin = np.isfinite(base)
    np.testing.assert_allclose(base[fin], other[fin], rtol=1e-5, atol=1e-6)


def test_evaluate_single_vmap_and_broadcast(random_programs):
    progs = random_programs[:6]
    x = np.random.default_rng(2).normal(size=(2, T.N_INPUTS)).astype(np.float32)
    # single program, jitted and vmapped over programs and over legs
    single = jax.jit(gp.evaluate)
    one = np.asarray([[single(progs[i], x[j]) for j in range(2)] for i in range(6)])
    vm = jax.vmap(jax.vmap(gp.evaluate, in_axes=(None, 0)), in_axes=(0, None))(progs, x)
    batched = gp.evaluate_batch(
        gp.Programs(progs.ops[:, None, :], progs.consts[:, None, :]), x[None, :, :]
    )
    assert batched.shape == (6, 2)
    np.testing.assert_allclose(np.asarray(vm), one, rtol=1e-6, equal_nan=True)
    np.testing.assert_allclose(np.asarray(batched), one, rtol=1e-6, equal_nan=True)


def test_invalid_programs_do_not_raise():
    ops = np.zeros((3, CFG.length), np.int32)
    ops[0, :2] = [T.ADD, T.SIN]  # underflow
    ops[1, :] = T.ERC  # overflow: 64 pushes into 26 slots
    consts = np.full((3, CFG.length), np.nan, np.float32)
    out = gp.evaluate_batch(gp.Programs(ops, consts), np.zeros(T.N_INPUTS, np.float32))
    assert out.shape == (3,)
    assert not bool(gp.is_valid(gp.Programs(ops, consts), CFG).any())


def test_lowered_is_bit_identical(random_programs):
    progs = random_programs
    x = np.random.default_rng(3).normal(0.0, 3.0, (progs.ops.shape[0], T.N_INPUTS))
    x = x.astype(np.float32)
    stack = np.asarray(gp.evaluate_batch(progs, x, CFG))
    low = np.asarray(gp.evaluate_lowered(gp.lower(progs), x, CFG))
    np.testing.assert_array_equal(stack, low)
    # broadcasting: programs [6, 1, L] against two legs [2, 11]
    sub = gp.lower(progs[:6])
    sub = gp.Lowered(sub.ops[:, None], sub.consts[:, None], sub.left[:, None])
    two = np.asarray(gp.evaluate_lowered(sub, x[:2], CFG))
    assert two.shape == (6, 2)
    want = np.asarray(gp.evaluate_batch(progs[:6], x[None, 0], CFG))
    np.testing.assert_array_equal(two[:, 0], want)
