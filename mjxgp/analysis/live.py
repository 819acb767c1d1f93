"""Stepping one individual through a stage in MuJoCo C, one control period per call: what the
interactive viewer (``mjxgp.view``) runs, and how an exported controller is checked in closed
loop against the reference path (:func:`mjxgp.sim.reference.simulate_stage`).

A controller here is any ``controller(k, sensors) -> q`` with k the control step, sensors
f[8] raw readings (accelerometer m/s^2, gyroscope rad/s, touch of the left and right foot N)
and q f[12] joint targets (rad, LEG_JOINTS order, left leg then right): the exported
controller's ``step`` has exactly this form, and :func:`project_controller` wraps the
project's own :func:`mjxgp.sim.cpg.controller_step` in it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim.cpg import initial_z, normalise_sensors
from mjxgp.sim.model import RobotIndex, robot_index
from mjxgp.sim.physics import SimConfig, initial_data, place_ground
from mjxgp.sim.reference import _controller
from mjxgp.sim.terrain import terrain_id

Controller = Callable[[int, np.ndarray], np.ndarray]


@dataclasses.dataclass
class Live:
    """A stage in progress (mutable: MjData advances in place). k: control steps done."""

    model: mujoco.MjModel
    data: mujoco.MjData
    idx: RobotIndex
    terrain: int
    n_substeps: int
    k: int = 0


def start(model: mujoco.MjModel, terrain: str, sim: SimConfig) -> Live:
    """The start state of a stage on ``terrain`` (as the reference path starts it)."""
    d = initial_data(model, terrain, sim.cpg)
    return Live(model, d, robot_index(model), terrain_id(terrain), sim.n_substeps(model))


def raw_sensors(live: Live) -> np.ndarray:
    """f[8]: accelerometer (3), gyroscope (3), touch left and right, as MuJoCo reads them."""
    s, idx = live.data.sensordata, live.idx
    return np.concatenate(
        [s[idx.accel_adr : idx.accel_adr + 3], s[idx.gyro_adr : idx.gyro_adr + 3], s[idx.touch_adr]]
    )


def advance(live: Live, controller: Controller) -> np.ndarray:
    """One control period: the controller's targets, then the period's physics steps with the
    contact planes placed before each (as in the reference path). Returns qpos after it."""
    q = np.asarray(controller(live.k, raw_sensors(live)), np.float64)
    live.data.ctrl[live.idx.leg_ctrl.ravel()] = q
    for _ in range(live.n_substeps):
        place_ground(live.data, live.idx, live.terrain)
        mujoco.mj_step(live.model, live.data)
    live.k += 1
    return live.data.qpos.copy()


def project_controller(
    rhs, params, sim: SimConfig, leg_range: np.ndarray, feedback: bool = True
) -> Controller:
    """The project's controller_step (the reference path's jitted one) as a Controller; it
    keeps z between calls. leg_range f[2, 6, 2] (rad)."""
    state = {"z": initial_z(sim.cpg)}
    rng = jnp.asarray(leg_range, jnp.float32)

    def control(k: int, sensors: np.ndarray) -> np.ndarray:
        s = jnp.asarray(np.asarray(sensors))  # float32, as the reference path converts
        norm = normalise_sensors(s[:3], s[3:6], s[6:], sim.cpg)
        if not feedback:
            norm = jnp.zeros_like(norm)
        z, q, _, _ = _controller(rhs, params, state["z"], np.int32(k), norm, rng, sim.cpg)
        state["z"] = z
        return np.asarray(q).ravel()

    return control


def champion_controller(ch) -> Controller:
    """project_controller of a champion (mjxgp.analysis.champion.Champion)."""
    from mjxgp.analysis.replay import _rhs
    from mjxgp.sim.physics import build_model

    params = jax.tree.map(jnp.asarray, ch.programs)
    rng = robot_index(build_model(ch.sim)).leg_range
    return project_controller(_rhs(ch.gp), params, ch.sim, rng)


VIEW_X = (-1.0, 4.0)  # m of terrain drawn in the viewer


def viewer_model(terrain: str, sim: SimConfig) -> mujoco.MjModel:
    """The robot with ``terrain`` drawn (mjxgp.analysis.video.visual_spec) and SimConfig's
    solver settings: the physics of build_model(sim), the contact unchanged."""
    from mjxgp.analysis.video import GROUND_RESOLUTION, visual_spec
    from mjxgp.sim.physics import apply_overrides
    from mjxgp.sim.terrain import height_np

    x = np.arange(VIEW_X[0], VIEW_X[1] + 1e-9, GROUND_RESOLUTION)
    spec = visual_spec(
        x, height_np(x, terrain), fixed_arms=sim.fixed_arms, capsule_feet=sim.capsule_feet
    )
    return apply_overrides(spec.compile(), sim)


def stage_of(ch, stage: str | None) -> tuple[str, float]:
    """(terrain, duration s) of ``stage``: an index into the champion's scenario (default 0) or
    a terrain name (the full slope ``sine`` runs the full_sine test's 80 s)."""
    from mjxgp.sim import SCENARIOS
    from mjxgp.sim.terrain import TERRAINS

    terrains = ch.scenario.terrains
    if stage is None or stage.lstrip("-").isdigit():
        i = int(stage or 0)
        if not 0 <= i < len(terrains):
            raise ValueError(
                f"stage={stage}: the champion's scenario has stages 0..{len(terrains) - 1} "
                f"({', '.join(terrains)}), or name a terrain ({', '.join(TERRAINS)})"
            )
        return terrains[i], ch.scenario.duration_s
    if stage not in TERRAINS:
        raise ValueError(f"stage={stage!r}: a stage index or one of {', '.join(TERRAINS)}")
    if stage == "sine":
        return stage, SCENARIOS["full_sine"].duration_s
    return stage, ch.scenario.duration_s


def view(ch, terrain: str, duration_s: float, speed: float = 1.0) -> None:
    """Replay a champion in MuJoCo's interactive viewer, paced to ``speed`` x real time; the
    window stays open after the stage until it is closed."""
    import time

    import mujoco.viewer

    m = viewer_model(terrain, ch.sim)
    lv = start(m, terrain, ch.sim)
    control = champion_controller(ch)
    steps = ch.sim.cpg.periods(duration_s)
    with mujoco.viewer.launch_passive(m, lv.data) as v:
        v.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        v.cam.trackbodyid = lv.idx.torso_body
        v.cam.distance, v.cam.azimuth, v.cam.elevation = 1.2, 100.0, -12.0
        t0 = time.perf_counter()
        while v.is_running() and lv.k < steps:
            advance(lv, control)
            v.sync()
            lag = t0 + lv.k * ch.sim.cpg.control_dt / speed - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
        while v.is_running():
            time.sleep(0.05)
