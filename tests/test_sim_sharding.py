"""Sharding the worlds over several devices gives the single-device result.

Flags are identical; displacements agree to float32 rounding (XLA vectorises a 3-world shard
and a 5-world batch differently, which moves the last bit, measured 4e-9 m). Runs in a
subprocess with two forced CPU host devices (XLA reads the flag at start-up)."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import dataclasses, jax, numpy as np
    from mjxgp.sim import SCENARIOS, gait, make_evaluator
    assert len(jax.devices()) == 2, jax.devices()
    sc = dataclasses.replace(SCENARIOS["updown"], duration_s=0.3)
    params = gait.variants(5)  # 5 worlds per stage: not a multiple of 2, so padding is used
    one = make_evaluator(sc, rhs=gait.gait_rhs, devices=jax.devices()[:1])(params)
    two = make_evaluator(sc, rhs=gait.gait_rhs)(params)
    for f in ("fitness", "forward", "lateral", "fell", "invalid"):
        a, b = np.asarray(getattr(one, f)), np.asarray(getattr(two, f))
        assert a.shape == b.shape, (f, a.shape, b.shape)
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=f)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=f)
    assert len(two.fitness.sharding.device_set) in (1, 2)
    print("SHARDED-OK", np.asarray(two.forward).ravel()[:3])
    """
)


def test_two_devices_equal_one():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED-OK" in out.stdout
