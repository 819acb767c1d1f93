"""sim.robust (issue 12): draws, each perturbation's effect on its own world only, MJX against
MuJoCo C in the same perturbed worlds, aggregation, and the evaluation keys of evolve.step.

One small MJX evaluator is compiled for the module (the hand-tuned gait plus an
accelerometer term, so sensor noise matters; 1 individual x 1 stage x 13 worlds, 0.6 s)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp import config as C
from mjxgp import evolve
from mjxgp.evolve.testing import fake_evaluator, fake_robust_evaluator
from mjxgp.sim import Scenario, SimConfig, gait, make_evaluator
from mjxgp.sim.cpg import CPGConfig
from mjxgp.sim.fitness import fitness
from mjxgp.sim.model import robot_index
from mjxgp.sim.physics import build_model
from mjxgp.sim.randomise import (
    MODEL_FIELDS,
    Perturbation,
    RobustConfig,
    aggregate,
    draw_worlds,
    identity,
    model_fields,
    nominal,
    perturb_c_model,
)
from mjxgp.sim.reference import simulate_stage

SCENARIO = Scenario(terrains=("flat",), duration_s=0.6)
STEPS = 30

# one perturbation of each kind (field, value) and the model fields it may change
KINDS: dict[str, tuple[str, object, tuple[str, ...]]] = {
    "friction": ("friction", 0.5, ("pair_friction",)),
    "mass": ("mass_scale", 1.1, ("body_mass", "body_inertia")),
    "torso": ("torso_mass", 0.3, ("body_mass", "body_inertia")),
    "kp": ("kp_scale", 0.8, ("actuator_gainprm", "actuator_biasprm")),
    "damping": ("damping_scale", 1.2, ("dof_damping",)),
    "armature": ("armature_scale", 1.05, ("dof_armature",)),
    "frictionloss": ("frictionloss_scale", 1.1, ("dof_frictionloss",)),
    "delay": ("delay", 0.012, ()),
    "jitter": ("jitter", 0.004, ()),
    "noise": ("noise", (0.5, 0.2), ()),
    "pose": ("pose", 0.05, ()),
    "push": ("push", (0.3, 0.1), ()),
}
K = len(KINDS) + 1  # world 0 stays unperturbed


def _rhs(params, inputs):
    return gait.gait_rhs(params, inputs) + 0.3 * inputs[..., 3]  # reads the accelerometer's x


def _sim(k: int = K) -> SimConfig:
    return SimConfig(cpg=CPGConfig(ramp_s=0.2), robust=RobustConfig(enabled=True, k=k))


@pytest.fixture(scope="module")
def nom():
    m = build_model(_sim())
    return nominal(m, robot_index(m))


def _one(nom, kind: str) -> Perturbation:
    field, value, _ = KINDS[kind]
    p = identity(nom)
    old = getattr(p, field)
    p = dataclasses.replace(
        p, **{field: jnp.broadcast_to(jnp.asarray(value, old.dtype), old.shape)}
    )
    if kind == "push":
        p = dataclasses.replace(p, push_step=jnp.int32(5))
    if kind in ("damping", "armature", "frictionloss"):  # the servo joints only, as drawn
        p = dataclasses.replace(p, **{field: jnp.where(nom.hinge_dofs, getattr(p, field), 1.0)})
    return p


def _batch(nom, worlds: dict[int, Perturbation]) -> Perturbation:
    """Perturbation[1, 1, K]: identity except the given worlds."""
    ps = [worlds.get(j, identity(nom)) for j in range(K)]
    return jax.tree.map(lambda *xs: jnp.stack(xs)[None, None], *ps)


@pytest.fixture(scope="module")
def evaluate():
    return make_evaluator(SCENARIO, _sim(), rhs=_rhs)


@pytest.fixture(scope="module")
def params():
    return jax.tree.map(lambda a: a[None], gait.hand_tuned())


@pytest.fixture(scope="module")
def unperturbed(evaluate, params, nom):
    return jax.device_get(evaluate(params, _batch(nom, {})))


def _worlds(r) -> np.ndarray:
    """f32[K, 2] each world's (forward, lateral)."""
    return np.stack([r.worlds.forward[0, 0], r.worlds.lateral[0, 0]], -1)


# --------------------------------------------------------------------------------------------
# Draws and model fields (no physics)
# --------------------------------------------------------------------------------------------


def test_same_key_same_worlds_and_ranges(nom) -> None:
    cfg = RobustConfig(enabled=True, k=4)
    keys = jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(1), jax.random.PRNGKey(2)])
    a = draw_worlds(keys, 2, cfg, nom, 0.02, STEPS)
    b = draw_worlds(keys, 2, cfg, nom, 0.02, STEPS)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.friction.shape == (3, 2, 4) and a.mass_scale.shape == (3, 2, 4, nom.nbody)
    np.testing.assert_array_equal(a.friction[0], a.friction[1])  # same key, same worlds
    assert not np.array_equal(a.friction[0], a.friction[2])
    assert len(np.unique(np.asarray(a.friction[2]))) == 8  # every (stage, world) its own
    assert np.all((a.friction >= 0.4) & (a.friction <= 1.0))
    assert np.all((a.torso_mass >= -0.3) & (a.torso_mass <= 0.3))
    assert np.all((a.delay >= 0) & (a.delay <= 0.02))
    assert np.all(a.damping_scale[..., ~nom.hinge_dofs] == 1.0)  # the free joint is left
    speed = np.linalg.norm(np.asarray(a.push), axis=-1)
    assert np.all(speed <= 0.3 + 1e-6)
    assert np.all((a.push_step >= 0.4 * STEPS) & (a.push_step < 0.9 * STEPS) | (speed == 0))
    off = RobustConfig(enabled=True, mass_scale=(1.0, 1.0), friction=None, push_speed=(0, 0))
    o = draw_worlds(keys, 1, off, nom, 0.02, STEPS)
    assert np.all(o.mass_scale == 1.0) and np.all(np.isnan(o.friction))
    assert np.all(o.push_step == -1)


@pytest.mark.parametrize("kind", list(KINDS))
def test_each_perturbation_changes_only_its_model_fields(nom, kind: str) -> None:
    """The one formula on both simulators: MJX's float32 fields equal MuJoCo C's."""
    base = {f: jnp.asarray(v, jnp.float32) for f, v in nom.fields.items()}
    got = model_fields(jnp, base, _one(nom, kind), nom)
    changed = {f for f in MODEL_FIELDS if not np.array_equal(got[f], base[f])}
    assert changed == set(KINDS[kind][2])
    c = perturb_c_model(build_model(_sim()), jax.tree.map(np.asarray, _one(nom, kind)), nom)
    for f in MODEL_FIELDS:
        np.testing.assert_allclose(getattr(c, f), got[f], rtol=1e-6, atol=1e-7)
    if kind == "friction":  # the sole-ground pairs' sliding friction, both directions
        np.testing.assert_array_equal(c.pair_friction[nom.ground_pairs, :2], 0.5)
        rest = nom.fields["pair_friction"][nom.ground_pairs, 2:]  # torsional, rolling kept
        np.testing.assert_array_equal(c.pair_friction[nom.ground_pairs, 2:], rest)
    if kind == "kp":  # a position servo's bias stays -kp
        np.testing.assert_allclose(c.actuator_biasprm[:, 1], -c.actuator_gainprm[:, 0])


def test_aggregation_modes() -> None:
    f = jnp.asarray([[0.3, -1.0, 0.1, 0.2, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0]], jnp.float32)
    fit, rep = aggregate(f, "mean", 0.0)
    np.testing.assert_allclose(fit, [-0.08, 1.0], rtol=1e-6)
    assert rep[0] == 4  # 0.0 is nearest the mean
    fit, rep = aggregate(f, "min", 0.0)
    np.testing.assert_array_equal(fit, [-1.0, 1.0])
    assert rep[0] == 1
    for q in (0.0, 0.25, 0.5, 1.0):
        fit, rep = aggregate(f, "quantile", q)
        np.testing.assert_array_equal(fit, np.quantile(f, q, axis=-1, method="nearest"))
        np.testing.assert_array_equal(jnp.take_along_axis(f, rep[:, None], -1)[:, 0], fit)


# --------------------------------------------------------------------------------------------
# The batched MJX worlds
# --------------------------------------------------------------------------------------------


def test_unperturbed_worlds_are_alike(unperturbed) -> None:
    w = _worlds(unperturbed)
    assert np.all(w == w[0])
    assert not unperturbed.worlds.fell.any() and not unperturbed.worlds.invalid.any()


@pytest.mark.parametrize("kind", list(KINDS))
def test_each_perturbation_changes_its_world_only(evaluate, params, nom, unperturbed, kind):
    j = 1 + list(KINDS).index(kind)
    r = jax.device_get(evaluate(params, _batch(nom, {j: _one(nom, kind)})))
    w, w0 = _worlds(r), _worlds(unperturbed)
    others = np.arange(K) != j
    np.testing.assert_array_equal(w[others], w0[others])  # bit for bit
    assert not np.array_equal(w[j], w0[j]), f"{kind} did not change world {j}"


def test_aggregate_and_representative_are_consistent(evaluate, params, nom, unperturbed):
    r = jax.device_get(
        evaluate(params, _batch(nom, {j + 1: _one(nom, k) for j, k in enumerate(KINDS)}))
    )
    w = r.worlds
    want = fitness(w.forward[0].T, w.lateral[0].T, w.fell[0].T, w.invalid[0], 1.0, 10.0)
    np.testing.assert_array_equal(w.fitness[0], want)  # eq. 8 per world column
    assert r.fitness[0] == pytest.approx(float(np.mean(w.fitness[0])), abs=1e-6)
    rep = int(w.representative[0])
    assert r.forward[0, 0] == w.forward[0, 0, rep] and r.fell[0, 0] == w.fell[0, 0, rep]
    assert rep == int(np.argmin(np.abs(w.fitness[0] - r.fitness[0])))


def test_compacting_finished_worlds_changes_no_perturbed_outcome(params, nom, toy_physics):
    """sim.compact_levels under sim.robust: each kind of perturbation in its own world, each
    pushed forward at its own period and speed, and an early stop that most worlds reach, some
    well before the end, so the physics batch shrinks (13 worlds, then 7); every world's
    outcome is the full batch's. With conftest's toy physics, which reads each world's own
    model fields, controls and velocity, so a slot that lost its world's model or command
    shows."""
    full_batch = make_evaluator(SCENARIO, _sim(), rhs=_rhs)
    pushed = {}
    for j, kind in enumerate(KINDS):
        p = _one(nom, kind)
        push = jnp.asarray((0.4 + 0.05 * j, 0.0), p.push.dtype)
        pushed[j + 1] = dataclasses.replace(p, push=push, push_step=jnp.int32(2 + 2 * j))
    pert = _batch(nom, pushed)
    went = np.asarray(full_batch(params, pert).worlds.forward[0, 0])
    assert len(np.unique(np.round(went, 4))) == K, went  # every world its own
    stop = 0.8 * np.quantile(went[1:], 1 / 3)  # most reach it, some well before the end
    early = dataclasses.replace(SCENARIO, max_forward_m=float(stop))
    assert early.max_forward_m > 0, went
    full = jax.device_get(full_batch.on(early)(params, pert))
    sim = dataclasses.replace(_sim(), compact_levels=1)
    r = jax.device_get(make_evaluator(early, sim, rhs=_rhs)(params, pert))
    for f in ("fell", "invalid"):
        np.testing.assert_array_equal(getattr(r.worlds, f), getattr(full.worlds, f), err_msg=f)
    for f in ("forward", "lateral", "fitness"):  # round-off: another batch size
        np.testing.assert_allclose(
            getattr(r.worlds, f), getattr(full.worlds, f), atol=1e-6, err_msg=f
        )
    assert np.mean(full.worlds.forward >= early.max_forward_m) > 0.5
    assert 0.5 <= r.simulated < 0.95, r.simulated


def test_mujoco_c_meets_the_same_worlds(evaluate, params, nom) -> None:
    """Drawn worlds (every kind at once) in MJX and, one by one, in MuJoCo C at the same
    settings agree to a few mm, while they differ from the unperturbed world by more."""
    pert = draw_worlds(
        jnp.asarray(jax.random.PRNGKey(5))[None],
        1,
        dataclasses.replace(_sim().robust, push_at=(0.2, 0.5)),
        nom,
        0.02,
        STEPS,
    )
    r = jax.device_get(evaluate(params, pert))
    base = simulate_stage(_rhs, gait.hand_tuned(), SCENARIO, 0, _sim())
    moved = []
    for j in (0, 1, 2):
        p = jax.tree.map(lambda a, j=j: np.asarray(a[0, 0, j]), pert)
        c = simulate_stage(_rhs, gait.hand_tuned(), SCENARIO, 0, _sim(), perturbation=p)
        assert abs(c.forward - r.worlds.forward[0, 0, j]) < 0.005
        assert abs(c.lateral - r.worlds.lateral[0, 0, j]) < 0.005
        assert c.fell == r.worlds.fell[0, 0, j]
        moved.append(np.hypot(c.forward - base.forward, c.lateral - base.lateral))
    assert max(moved) > 0.02


# --------------------------------------------------------------------------------------------
# evolve.step: the evaluation keys (fake evaluator, no physics)
# --------------------------------------------------------------------------------------------

BASE = C.load_config(["exp=smoke"])
ROBUST = C.load_config(["exp=smoke", "sim.robust.enabled=true", "sim.robust.k=2"])


def _run(cfg: C.TrainConfig, generations: int, state=None):
    ec = C.evolve_config(cfg)
    if state is None:
        seeds = evolve.seed_programs(cfg.n_seeds, cfg.gp)
        state = evolve.jit_init(ec, evolve.initial_key(cfg.seed), seeds)[0]
    fake = fake_robust_evaluator(1) if cfg.sim.robust.enabled else fake_evaluator(1)
    states = [state]
    for _ in range(generations):
        states.append(evolve.jit_step(states[-1], fake, ec)[0])
    return states


def _keys(state: evolve.EvolutionState, cfg: C.TrainConfig):
    return evolve.evaluation_keys(state, C.evolve_config(cfg))


def test_evaluation_keys_fresh_common_and_fixed() -> None:
    s0 = _run(ROBUST, 0)[0]
    assert _keys(s0, BASE) is None
    keys = np.asarray(_keys(s0, ROBUST))
    assert keys.shape == (ROBUST.runs, len(ROBUST.controllers), ROBUST.population, 2)
    assert np.all(keys == keys[:, :, :1])  # common: one population, the same worlds
    assert len({tuple(k) for k in keys[:, :, 0].reshape(-1, 2)}) == 4  # per run and controller
    apart = dataclasses.replace(
        ROBUST,
        sim=dataclasses.replace(
            ROBUST.sim, robust=dataclasses.replace(ROBUST.sim.robust, common=False)
        ),
    )
    own = np.asarray(_keys(s0, apart)).reshape(-1, 2)
    assert len({tuple(k) for k in own}) == own.shape[0]
    s1 = dataclasses.replace(s0, keys=jax.vmap(jax.vmap(lambda k: jax.random.split(k)[1]))(s0.keys))
    assert not np.array_equal(_keys(s1, ROBUST), keys)  # fresh each generation
    fixed = dataclasses.replace(
        ROBUST,
        sim=dataclasses.replace(
            ROBUST.sim, robust=dataclasses.replace(ROBUST.sim.robust, fresh=False)
        ),
    )
    np.testing.assert_array_equal(_keys(s1, fixed), _keys(s0, fixed))


def test_robust_step_keeps_the_variation_keys_and_resumes_exactly() -> None:
    plain, robust = _run(BASE, 3), _run(ROBUST, 3)
    for a, b in zip(plain, robust, strict=True):  # variation streams untouched
        np.testing.assert_array_equal(a.keys, b.keys)
    assert not np.array_equal(plain[1].parents.fitness, robust[1].parents.fitness)
    # a checkpoint holds evolve.to_tree(state) as numpy: resuming meets the same worlds
    tree = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), evolve.to_tree(robust[2]))
    resumed = _run(ROBUST, 1, evolve.from_tree(tree, robust[2]))[-1]
    for x, y in zip(jax.tree.leaves(resumed), jax.tree.leaves(robust[3]), strict=True):
        np.testing.assert_array_equal(x, y)
