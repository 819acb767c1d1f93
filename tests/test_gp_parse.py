"""Infix parser / printer round trips, parse errors and host-side validation."""

from __future__ import annotations

import re

import jax
import numpy as np
import pytest

from mjxgp import gp
from mjxgp.gp import tokens as T

CFG = gp.GPConfig(p_point_mutation=0.1)  # same as the other gp test modules


def _sum_of(n: int) -> str:
    """A balanced sum of n `phi`s: 2n - 1 tokens, depth ~log2(n), so length binds first."""
    if n == 1:
        return "phi"
    return f"({_sum_of(n // 2)} + {_sum_of(n - n // 2)})"


TEXTS = [
    "-0.5*(z - 0.2) + 0.3*cos(phi + pi/2)",
    "2*exp(3*(cos(phi - pi/2) - 1))*phidot",
    "sigmoid(ax * 2.5) - step(gy) / (t_own + t_other)",
    "-pi/6 + -pi + pi/4 - -pi/3 * (-pi/2)",
    "z / pi / 2",
    "x * pi / 2".replace("x", "gz"),
    "-(phi + 1e-3) * -1.5e+2",
    "0 - 0.0 + 0",
    "sin(cos(exp(sigmoid(step(az)))))",
    "1 - (2 - (3 - 4)) + (1 + 2) + 3 * (4 / 5 / 6)",
]


@pytest.mark.parametrize("text", TEXTS)
def test_text_round_trip(text):
    p = gp.parse(text, CFG)
    gp.validate(p, CFG)
    back = gp.to_infix(p)
    q = gp.parse(back, CFG)
    np.testing.assert_array_equal(p.ops, q.ops)
    np.testing.assert_array_equal(p.consts, q.consts)
    assert gp.to_infix(q) == back
    x = np.linspace(-1.2, 1.3, T.N_INPUTS).astype(np.float32)
    assert float(gp.evaluate(p, x)) == pytest.approx(float(gp.evaluate(q, x)), nan_ok=True)


def test_angle_constants_and_folding():
    ops = gp.parse("pi/2", CFG).ops
    assert ops[0] == T.ANGLE_FIRST + T.ANGLE_NAMES.index("pi/2") and ops[1] == T.PAD
    assert gp.parse("-pi/3", CFG).ops[0] == T.ANGLE_FIRST + T.ANGLE_NAMES.index("-pi/3")
    assert gp.parse("-pi", CFG).ops[0] == T.ANGLE_FIRST + T.ANGLE_NAMES.index("-pi")
    assert gp.parse("0", CFG).ops[0] == T.ZERO
    assert gp.parse("pi/2.0", CFG).ops[2] == T.DIV  # a float literal stays a division
    # z/pi/2 is (z/pi)/2: no folding across precedence
    np.testing.assert_array_equal(
        gp.parse("z/pi/2", CFG).ops[:5], [T.IN_FIRST + 2, T.ANGLE_FIRST + 9, T.DIV, T.ERC, T.DIV]
    )
    p = gp.parse("-0.5", CFG)
    assert p.ops[0] == T.ERC and p.consts[0] == np.float32(-0.5)


def test_random_population_round_trip():
    pop = gp.init_population(jax.random.key(8), CFG, 32, True)
    key = jax.random.key(1)
    for _ in range(3):  # a few generations for bigger trees
        key, k = jax.random.split(key)
        fit = np.asarray(pop.ops != T.PAD).sum((1, 2)).astype(np.float32)
        pop = gp.next_generation_jit(k, pop, fit, CFG, True)
    ops, consts = np.asarray(pop.ops), np.asarray(pop.consts)
    texts = [
        [gp.to_infix(gp.Programs(ops[i, j], consts[i, j])) for j in range(4)] for i in range(32)
    ]
    again = gp.parse_population(texts, CFG)
    np.testing.assert_array_equal(again.ops, ops)
    np.testing.assert_array_equal(again.consts, consts)
    x = np.random.default_rng(0).normal(size=(32, 4, T.N_INPUTS)).astype(np.float32)
    a = np.asarray(gp.evaluate_batch(pop, x))
    b = np.asarray(gp.evaluate_batch(again, x))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty expression"),
        ("sin x", "function 'sin' at position 0 needs '('"),
        ("1 +", "at position 3, found end of text"),
        ("foo + 1", "unknown name 'foo' at position 0"),
        ("(phi + 1", "expected ')' at position 8"),
        ("phi $ 2", "unexpected character '$' at position 4"),
        ("phi 2", "unexpected '2' at position 4"),
        ("sin(" * 25 + "z" + ")" * 25, "depth 26 exceeds max_depth=25"),
        (_sum_of(CFG.length // 2 + 1), f"{CFG.length + 1} tokens, more than L={CFG.length}"),
        ("1e60", "overflows float32"),
    ],
)
def test_parse_errors(text, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        gp.parse(text, CFG)


def test_sensor_names_rejected_for_controller1():
    with pytest.raises(ValueError, match="sensor input 'gx' at position 6"):
        gp.parse("phi + gx", CFG, sensors=False)


def test_parse_individual_names_program():
    with pytest.raises(ValueError, match="program 2: unknown name"):
        gp.parse_individual(["phi", "z", "bogus", "0"], CFG)
    with pytest.raises(ValueError, match="needs 4 expressions"):
        gp.parse_individual(["phi"], CFG)
    ind = gp.parse_individual(["phi", "z", "phidot", "0"], CFG)
    assert ind.ops.shape == (4, CFG.length)


def _broken(edit):
    pop = gp.parse_population([["phi", "z + 1", "sin(phidot)", "0"]] * 3, CFG)
    ops, consts = pop.ops.copy(), pop.consts.copy()
    edit(ops, consts)
    return gp.Programs(ops, consts)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda o, c: o.__setitem__((1, 2, 0), 99), r"program \(1, 2\): opcode out of range"),
        (lambda o, c: o.__setitem__((2, 0, 5), T.ERC), r"program \(2, 0\): non-PAD token after"),
        (lambda o, c: o.__setitem__((0, 3, 0), T.PAD), r"program \(0, 3\): empty program"),
        (lambda o, c: o.__setitem__((1, 1, 2), T.PAD), r"program \(1, 1\): does not leave"),
        (lambda o, c: o.__setitem__((1, 1, 1), T.SIN), r"program \(1, 1\): stack underflow at"),
        (lambda o, c: c.__setitem__((0, 1, 1), np.nan), r"program \(0, 1\): non-finite"),
    ],
)
def test_validate_names_fault(edit, message):
    bad = _broken(edit)
    with pytest.raises(ValueError, match=message):
        gp.validate(bad, CFG)
    assert not bool(gp.is_valid(bad, CFG).all())


def test_validate_depth_and_length():
    deep = "z"
    for _ in range(25):
        deep = f"sin({deep})"  # depth 26
    with pytest.raises(ValueError, match="depth exceeds max_depth=25"):
        gp.validate(gp.parse(deep, gp.GPConfig(max_depth=30)), CFG)
    with pytest.raises(ValueError, match="length 32"):
        gp.validate(gp.parse("phi", gp.GPConfig(length=32)), CFG)
