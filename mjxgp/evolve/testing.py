"""A fake evaluator with the simulator's signature, for tests and dry runs of the loop.

It scores individuals from their tokens alone (no physics), so a generation compiles and runs in
seconds on a CPU, yet different programs get different, deterministic fitnesses.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mjxgp.gp import PAD, Programs


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FakeResult:
    """Same fields as :class:`mjxgp.sim.EvalResult`: fitness f32[N]; forward, lateral f32[N, S]
    (m); fell bool[N, S]; invalid bool[N]."""

    fitness: jax.Array
    forward: jax.Array
    lateral: jax.Array
    fell: jax.Array
    invalid: jax.Array


@functools.cache
def fake_evaluator(n_stages: int = 1) -> Callable[[Programs], FakeResult]:
    """``Programs[N, 4, L] -> FakeResult``; one shared jitted function per stage count."""

    @jax.jit
    def evaluate(programs: Programs) -> FakeResult:
        # Integer arithmetic only until one final division: the result is bitwise the same
        # whatever the batch size (float reductions are not), so tests can compare a run alone
        # with the same run inside a bigger batch exactly.
        used = (programs.ops != PAD).astype(jnp.int32)  # [N, 4, L]
        q = jnp.round(programs.consts).astype(jnp.int32) % 97
        mix = (programs.ops * 31 + q * 7 + jnp.arange(programs.ops.shape[-1]) % 13) * used
        score = jnp.sum(mix % 101, axis=(-2, -1))  # [N]
        length = jnp.sum(used, axis=(-2, -1))
        stages = [((score * (s + 3) + length) % 1000 - 400) / 1000.0 for s in range(n_stages)]
        forward = jnp.stack(stages, -1).astype(jnp.float32)  # [N, S], "metres"
        lateral = ((score % 21 - 10) / 200.0).astype(jnp.float32)[:, None] * jnp.ones_like(forward)
        fell = forward < -0.3
        invalid = length > 4 * programs.ops.shape[-1] - 4
        # eq. 8 with c_fall = 0.2 and c_nan = 10; exact in float32 for these small values
        fitness = jnp.where(fell, forward - 0.2, forward) - jnp.abs(lateral)
        fitness = fitness[:, 0] if n_stages == 1 else jnp.mean(fitness, axis=-1)
        return FakeResult(fitness - 10.0 * invalid, forward, lateral, fell, invalid)

    return evaluate


@functools.cache
def fake_robust_evaluator(n_stages: int = 1) -> Callable[[Programs, jax.Array], FakeResult]:
    """``(Programs[N, 4, L], keys uint32[N, 2]) -> FakeResult`` for ``sim.robust``: the fake's
    scores plus a "perturbation" of up to 1 cm drawn from each individual's key, so tests can
    see which key an individual was evaluated with."""
    plain = fake_evaluator(n_stages)

    @jax.jit
    def evaluate(programs: Programs, keys: jax.Array) -> FakeResult:
        r = plain(programs)
        noise = jax.vmap(lambda k: jax.random.uniform(k, (), jnp.float32, 0.0, 0.01))(keys)
        return dataclasses.replace(r, fitness=r.fitness + noise, forward=r.forward + noise[:, None])

    return evaluate


def make_fake_evaluate(cfg: Any) -> Callable[..., FakeResult]:
    """``train.run(..., make_evaluate=make_fake_evaluate)``: the fake for ``cfg``'s stages.

    ``cfg`` is the command's TrainConfig, read by its fields (``scenario.terrains``,
    ``sim.robust``) so that this layer does not import the command's config."""
    if cfg.sim.robust.enabled:
        return fake_robust_evaluator(len(cfg.scenario.terrains))
    return fake_evaluator(len(cfg.scenario.terrains))
