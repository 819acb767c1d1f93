"""Terrains: ground height h(x) along the forward axis, and the contact planes that realise it.

Frames and units (stated once for the whole package): metres and radians; world z is up,
forward is +x and lateral is +y (left). The paper calls forward "z" and lateral "x".

Every terrain is flat across (no dependence on y). The slopes follow the paper: smooth,
5.5 cm high, 50 cm long, steepest (9.8 degrees) midway. A raised cosine
h(x) = (H/2)(1 - cos(pi (x - x0) / L)) fits all three numbers exactly: its steepest slope is
pi H / (2 L) = 0.1728 = 9.80 degrees.

MJX meets a heightfield against the feet at several times the cost of a plane (on a 12-joint
probe biped, MJX on CPU: 1.8k steps/s with box feet on a heightfield, 10.9k with corner spheres,
31k on a plane). Because h is smooth and the contact spheres are small, each
foot sphere instead gets its own plane, placed at every physics step tangent to h under the
sphere. For a curvature radius >= 0.9 m (the slopes' tightest) and 5 mm spheres the contact
point is off by under 0.02 mm, so this is the heightfield's contact at a plane's price.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

TERRAINS: tuple[str, ...] = ("flat", "up", "down", "sine", "up_low", "down_low")
"""Terrain names, in the order of their integer ids.

flat: h = 0.  up: 0, then the raised cosine up to H, then H.  down: H, down to 0, then 0.
sine: H, down to 0 and back up to H over 2 L (the paper's 80 s "full slope" test).
up_low, down_low: up and down at LOW_SLOPE_SCALE x H, for the paper's "smaller slopes" test.
"""

SLOPE_HEIGHT = 0.055  # m, H
SLOPE_LENGTH = 0.5  # m, L (one half-period of the cosine)
TOES_X = 0.06  # m: the soles' front edges ahead of the torso origin, standing (0.0575)
SLOPE_START_X = TOES_X + 0.10  # m: the slope begins 10 cm ahead of the toes (the paper's)
LOW_SLOPE_SCALE = 0.5  # the lower slopes: 2.75 cm high, steepest 4.9 degrees

# per terrain id: profile (0 flat, 1 rise, 2 fall, 3 fall then rise) and height scale.
# numpy, not jnp: importing this module must not start a JAX backend (jax.distributed).
_PROFILE = np.array([0, 1, 2, 3, 1, 2], np.int32)
_SCALE = np.array([1.0, 1.0, 1.0, 1.0, LOW_SLOPE_SCALE, LOW_SLOPE_SCALE], np.float32)


def terrain_id(name: str) -> int:
    """The integer id of a terrain name; a clear error for an unknown one."""
    if name not in TERRAINS:
        raise ValueError(f"unknown terrain {name!r}; valid terrains: {', '.join(TERRAINS)}")
    return TERRAINS.index(name)


def slope_end_x(name: str) -> float | None:
    """Forward position (m) where the terrain's last slope ends, None for flat ground. The
    torso starts at x = 0, so this is also the forward displacement that crosses every slope."""
    lengths = (0, 1, 1, 2)[int(_PROFILE[terrain_id(name)])]  # slope lengths the profile spans
    return SLOPE_START_X + lengths * SLOPE_LENGTH if lengths else None


def _rise(x: jax.Array) -> jax.Array:
    """0 before the slope, raised cosine over [x0, x0 + L], 1 after: the unit climb."""
    u = jnp.clip((x - SLOPE_START_X) / SLOPE_LENGTH, 0.0, 1.0)
    return 0.5 * (1.0 - jnp.cos(jnp.pi * u))


def height(x: jax.Array, terrain: jax.Array | int) -> jax.Array:
    """Ground height (m) at forward position x (m) on terrain id `terrain`; broadcasts."""
    up = _rise(x)
    # sine: down over [x0, x0 + L], then up over [x0 + L, x0 + 2 L]
    sine = 1.0 - _rise(x) + _rise(x - SLOPE_LENGTH)
    profile = jnp.asarray(_PROFILE)[terrain]
    unit = jnp.select(
        [profile == 0, profile == 1, profile == 2], [jnp.zeros_like(x), up, 1.0 - up], sine
    )
    return SLOPE_HEIGHT * jnp.asarray(_SCALE)[terrain] * unit


def slope(x: jax.Array, terrain: jax.Array | int) -> jax.Array:
    """dh/dx (dimensionless) at x; broadcasts over x."""
    grad = jax.grad(lambda xi: height(xi, terrain))
    return jnp.vectorize(grad)(x)


def contact_planes(points: jax.Array, terrain: jax.Array | int) -> tuple[jax.Array, jax.Array]:
    """Poses of the ground planes tangent to h below each contact point.

    points: f32[K, 3] world positions of the foot spheres.
    Returns (pos f32[K, 3], quat f32[K, 4]) for the K mocap planes: each plane touches h at
    the sphere's x and is tilted about the lateral axis by atan(dh/dx).
    """
    x = points[:, 0]
    pos = jnp.stack([x, points[:, 1], height(x, terrain)], axis=-1)
    half = 0.5 * jnp.arctan(slope(x, terrain))
    # rotation about +y by -theta turns the plane's normal from +z to (-h', 0, 1)/norm
    quat = jnp.stack([jnp.cos(half), jnp.zeros_like(x), -jnp.sin(half), jnp.zeros_like(x)], -1)
    return pos, quat


_height = jax.jit(height)  # one compile per shape of x, not one per operation


def height_np(x: np.ndarray, name: str) -> np.ndarray:
    """Host-side height profile (float32, as the MJX rollout's) for the MuJoCo C replay, plots
    and heightfields."""
    return np.asarray(_height(jnp.asarray(x, jnp.float32), terrain_id(name)))
