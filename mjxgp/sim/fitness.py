"""Fitness, eq. 8 of the paper."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def fitness(
    forward: jax.Array,
    lateral: jax.Array,
    fell: jax.Array,
    invalid: jax.Array,
    c_fall: float,
    c_nan: float,
) -> jax.Array:
    """f = mean over stages of (dz - |dx| - c_fall v_fall) - c_nan v_nan.

    forward, lateral: f32[N, S] torso displacement (m); fell: bool[N, S]; invalid: bool[N]
    (v_nan). Returns f32[N], always finite: a non-finite displacement counts as 0 and is
    already flagged in `invalid` by the rollout.
    """
    forward = jnp.where(jnp.isfinite(forward), forward, 0.0)
    lateral = jnp.where(jnp.isfinite(lateral), lateral, 0.0)
    per_stage = forward - jnp.abs(lateral) - c_fall * fell.astype(jnp.float32)
    return jnp.mean(per_stage, axis=-1) - c_nan * invalid.astype(jnp.float32)
