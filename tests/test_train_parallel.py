"""Data parallelism: the loop's bc and a2c updates on a 4-device CPU mesh equal the 1-device ones.

The 4 host devices exist only in a fresh process (XLA_FLAGS is read when the CPU backend
starts), so that side runs in a subprocess that saves its results; the 1-device side runs here,
where its programs are the suite's own (the same configs: bc rendering its frames as the gradient
test trains it, the fixture run's a2c). On one device the loop runs a2c's rollout as a program of
its own, on several the whole update as one (mindjax.train.loop): the test compares the two.
"""

import json
import os
import subprocess

import numpy as np

import train_helpers as th

UPDATES = 2
# the suite's configs, from the fixture run's models
CONFIGS = {"bc": {"bc.cache": False}, "a2c": {}}


def updates_on(devices, tiny, fixture, out) -> dict:
    """{stage: results} of UPDATES loop updates (build_stage, the update it builds: a2c's rollout and
    loss programs) of each of CONFIGS on `devices`: the parameters before and after, the last loss and
    gradient norm, whether every batch leaf was split over the devices and the parameters replicated."""
    import jax

    from mindjax.train.loop import build_stage

    n = len(devices)
    res = {}
    for stage, extra in CONFIGS.items():
        cfg = th.run_config("mind", **extra)
        with build_stage(stage, tiny, os.path.join(out, f"{stage}-{n}"), cfg, init_from=fixture, devices=devices) as b:
            state, dp = b.state, b.dp
            init = [np.asarray(x) for x in jax.device_get(jax.tree.leaves(state.params))]  # (donated below)
            sharded = []
            for step in range(UPDATES):
                batch = dp.shard(b.batches.batch_at(step))
                sharded += [len(x.sharding.device_set) == n and len(x.addressable_shards) == n
                            and all(s.data.shape[0] == x.shape[0] // n for s in x.addressable_shards)
                            for x in jax.tree.leaves(batch)]
                state, terms, metrics = b.update(state, b.frozen, batch)
            leaves = jax.tree.leaves(state.params)
            res[stage] = {"init": init, "params": [np.asarray(x) for x in jax.device_get(leaves)],
                          "loss": float(terms["loss"]), "grad_norm": float(metrics["grad_norm"]),
                          "sharded": all(sharded), "n_batch_leaves": len(sharded) // UPDATES,
                          "params_replicated": all(len(x.sharding.device_set) == n and x.sharding.is_fully_replicated
                                                   for x in leaves)}
    return res


SCRIPT = r"""
import json, os, sys
import jax, numpy as np
TINY, FIXTURE, OUT, TESTS = sys.argv[1:5]
sys.path.insert(0, TESTS)
from test_train_parallel import updates_on
devices = jax.devices()
res = updates_on(devices, TINY, FIXTURE, OUT)
for stage, r in res.items():
    np.savez(os.path.join(OUT, f"{stage}.npz"), *r.pop("params"))
    r.pop("init")
print(json.dumps({"devices": len(devices), "platform": devices[0].platform, **res}))
"""


def test_four_device_updates_equal_one_device(tiny, mind_run, tmp_path):
    import jax

    env = th.subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    p = subprocess.Popen([th.PYTHON, "-c", SCRIPT, tiny, mind_run, str(tmp_path), os.path.dirname(__file__)],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = p.communicate(timeout=600)
    finally:
        p.kill()
    ones = updates_on(jax.devices()[:1], tiny, mind_run, str(tmp_path))
    assert p.returncode == 0, stderr[-4000:]
    out = json.loads(stdout.strip().splitlines()[-1])
    assert out["devices"] == 4 and out["platform"] == "cpu"
    for stage in CONFIGS:
        r, one = out[stage], ones[stage]
        with np.load(tmp_path / f"{stage}.npz") as f:
            many = [f[f"arr_{i}"] for i in range(len(f.files))]
        assert len(many) == len(one["params"])
        assert r["n_batch_leaves"] > 5, r
        assert r["sharded"], f"{stage}: a batch leaf is not split over the 4 devices"
        assert r["params_replicated"] and one["params_replicated"], f"{stage}: the updated parameters are not replicated"
        change = max(float(np.max(np.abs(a - b))) for a, b in zip(one["params"], one["init"]))
        assert change > 1e-4, f"{stage}: the updates changed nothing ({change})"
        # the devices sum the gradient in another order: float noise, which Adam's normalisation
        # amplifies where a gradient element is small (each step moves a parameter by up to lr,
        # whatever the gradient's size), so the parameters agree to a share of the change the
        # updates made, not to a fixed float tolerance (bc measured 1.8e-5 apart)
        diff = max(float(np.max(np.abs(a - b))) for a, b in zip(one["params"], many))
        assert diff <= 0.02 * change, f"{stage}: 4 devices differ from 1 (max abs diff {diff}, change {change})"
        assert abs(one["loss"] - r["loss"]) <= 1e-4 * (1 + abs(one["loss"])), (one["loss"], r["loss"])
        # Adam's step barely depends on the gradient's scale, so equal parameters do not show that the
        # devices' gradients are averaged (not summed): the gradient's norm does
        g1, g4 = one["grad_norm"], r["grad_norm"]
        assert g1 > 0 and abs(g1 - g4) <= 1e-4 * g1, (g1, g4)
