"""The hand-tuned CPG gait of eq. 1, the seed of every evolution.

z_dot = -alpha (z - O - s(phi)) + s'(phi) phidot, i.e. relaxation towards the offset O plus the
motion primitives s(phi) (Matos and Santos 2012), written so that z follows O + s(phi):
- balancing: a sine on hip roll (the ankle roll follows it through the foot-parallel rule);
- compass: a sine on hip pitch (and so on the ankle pitch);
- flexion: a bell-shaped (von Mises) bump on hip pitch and knee during the leg's swing;
- hip yaw: relaxation to its offset only.
The primitive values were not published; these are ours, tuned in MuJoCo C and MJX (see
BENCHMARKS.md for what they achieve). The same gait is available as a plain JAX right-hand
side (`gait_rhs`) and as four infix motor programs (`seed_texts`) for the GP engine.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjxgp.gp.tokens import INPUT_NAMES

_PHI, _PHIDOT, _Z = (INPUT_NAMES.index(n) for n in ("phi", "phidot", "z"))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Parameters of eq. 1 for the four motor programs (angles in rad, alpha in 1/s)."""

    offset: jax.Array  # f32[4] O for (hip roll, hip yaw, hip pitch, knee)
    alpha: jax.Array  # f32 relaxation rate
    balance: jax.Array  # f32 hip-roll sine amplitude
    compass: jax.Array  # f32 hip-pitch sine amplitude
    flex_hip: jax.Array  # f32 bell amplitude on hip pitch
    flex_knee: jax.Array  # f32 bell amplitude on knee
    flex_phase: jax.Array  # f32 phase of the bell's peak (swing middle)
    flex_width: jax.Array  # f32 kappa of the von Mises bell (larger = narrower)


def hand_tuned() -> GaitParams:
    """The base gait."""
    f = jnp.float32
    return GaitParams(
        offset=jnp.array([0.0, 0.0, 0.35, 0.7], jnp.float32),
        alpha=f(5.0),
        balance=f(0.08),
        compass=f(0.02),
        flex_hip=f(0.2),
        flex_knee=f(0.30),
        flex_phase=f(np.pi / 2),
        flex_width=f(2.0),
    )


def variants(n: int = 10, seed: int = 0, scale: float = 0.1) -> GaitParams:
    """n seed gaits, stacked on a leading axis: the base gait first, then small perturbations
    (each amplitude and rate times 1 +- `scale`, offsets +- 0.03 rad), as in paper section 3.3."""
    base = hand_tuned()
    rng = np.random.default_rng(seed)

    def one(i: int) -> GaitParams:
        if i == 0:
            return base
        u = lambda: jnp.float32(1.0 + scale * rng.uniform(-1, 1))  # noqa: E731
        return dataclasses.replace(
            base,
            offset=base.offset + jnp.asarray(rng.uniform(-0.03, 0.03, 4) * [1, 1, 1, 1], "f4"),
            alpha=base.alpha * u(),
            balance=base.balance * u(),
            compass=base.compass * u(),
            flex_hip=base.flex_hip * u(),
            flex_knee=base.flex_knee * u(),
        )

    gaits = [one(i) for i in range(n)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *gaits)


def _primitives(p: GaitParams, phi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(s f32[..., 4], ds/dphi f32[..., 4]) of the motion primitives at phase phi."""
    u = phi - p.flex_phase
    bell = jnp.exp(p.flex_width * (jnp.cos(u) - 1.0))
    dbell = -p.flex_width * jnp.sin(u) * bell
    zero = jnp.zeros_like(phi)
    # compass: -cos(phi) passes zero moving forward at mid-swing (phi = pi / 2)
    s = jnp.stack(
        [
            p.balance * jnp.sin(phi),
            zero,
            -p.compass * jnp.cos(phi) + p.flex_hip * bell,
            p.flex_knee * bell,
        ],
        -1,
    )
    ds = jnp.stack(
        [
            p.balance * jnp.cos(phi),
            zero,
            p.compass * jnp.sin(phi) + p.flex_hip * dbell,
            p.flex_knee * dbell,
        ],
        -1,
    )
    return s, ds


def gait_rhs(p: GaitParams, inputs: jax.Array) -> jax.Array:
    """Right-hand side of eq. 1: inputs f32[2, 4, 11] -> z_dot f32[2, 4] (rad/s)."""
    phi, phidot, z = inputs[..., 0, _PHI], inputs[..., 0, _PHIDOT], inputs[..., _Z]
    s, ds = _primitives(p, phi)
    return -p.alpha * (z - p.offset - s) + ds * phidot[..., None]


def seed_texts(n: int = 10, seed: int = 0) -> list[tuple[str, str, str, str]]:
    """The n seed gaits as infix motor programs (hip roll, hip yaw, hip pitch, knee).

    Each text is exactly gait_rhs for that variant (tests check it through the interpreter).
    """
    g = jax.tree.map(np.asarray, variants(n, seed))
    out = []
    for i in range(n):
        a, o = float(g.alpha[i]), [float(v) for v in g.offset[i]]
        b, c = float(g.balance[i]), float(g.compass[i])
        fh, fk = float(g.flex_hip[i]), float(g.flex_knee[i])
        mu, k = float(g.flex_phase[i]), float(g.flex_width[i])
        bell = f"exp({k!r}*(cos(phi - {mu!r}) - 1))"
        dbell = f"({-k!r}*sin(phi - {mu!r})*{bell})"
        out.append(
            (
                f"-{a!r}*(z - {o[0]!r} - {b!r}*sin(phi)) + {b!r}*cos(phi)*phidot",
                f"-{a!r}*(z - {o[1]!r})",
                f"-{a!r}*(z - {o[2]!r} + {c!r}*cos(phi) - {fh!r}*{bell})"
                f" + ({c!r}*sin(phi) + {fh!r}*{dbell})*phidot",
                f"-{a!r}*(z - {o[3]!r} - {fk!r}*{bell}) + {fk!r}*{dbell}*phidot",
            )
        )
    return out
