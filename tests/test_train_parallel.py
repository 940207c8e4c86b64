"""Data parallelism: a bc and an a2c update on a 4-device CPU mesh equal the 1-device update.

The 4 host devices exist only in a fresh process (XLA_FLAGS is read when the CPU backend
starts), so the comparison runs in a subprocess that prints one JSON object.
"""

import json
import subprocess

import train_helpers as th

SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
from mindjax.data import load_dataset
from mindjax.train.agent import Agent
from mindjax.train.config import load_config
from mindjax.train.loop import STAGE_DEFS, StageData, camera_for, template_state
from mindjax.train.parallel import DataParallel
from mindjax.train.stage import StageContext, make_update

SMALL, B, UPDATES = json.loads(sys.argv[2]), 8, 2
ds = load_dataset(sys.argv[1])
devices = jax.devices()
out = {"devices": len(devices), "platform": devices[0].platform}
for stage in ("bc", "a2c"):
    cfg = load_config("mind", overrides={**SMALL, f"{stage}.batch_size": B, f"{stage}.lr": 1e-3})
    st, agent = STAGE_DEFS[stage], Agent(cfg.agent)
    ctx = StageContext(agent, cfg.stage(stage), camera_for(cfg.agent), path_length=int(ds.config.max_actions))
    frozen0 = agent.init(jax.random.key(1), st.needed("mind"))  # fresh frozen models
    state0 = template_state(st, ctx, jax.random.key(2))  # a2c: a fresh navigator in place of bc's
    data = StageData(ds, B, seed=0)
    res = {}
    for n in (1, len(devices)):
        dp = DataParallel(devices[:n])
        dp.check_batch_size(B)
        update = dp.jit(make_update(st, ctx)[0])
        state, frozen = dp.replicate(state0), dp.replicate(frozen0)
        sharded = []
        for step in range(UPDATES):
            batch = dp.shard(data.batch_at(step))
            sharded += [len(x.sharding.device_set) == n and len(x.addressable_shards) == n
                        and all(s.data.shape[0] == x.shape[0] // n for s in x.addressable_shards)
                        for x in jax.tree.leaves(batch)]
            state, terms, metrics = update(state, frozen, batch)
        leaves = jax.tree.leaves(state.params)
        res[n] = {"params": [np.asarray(x) for x in jax.device_get(leaves)],
                  "loss": float(terms["loss"]), "grad_norm": float(metrics["grad_norm"]), "sharded": all(sharded), "n_batch_leaves": len(sharded) // UPDATES,
                  "params_replicated": all(len(x.sharding.device_set) == n and x.sharding.is_fully_replicated
                                           for x in leaves)}
    one, many = res[1], res[len(devices)]
    init = [np.asarray(x) for x in jax.tree.leaves(state0.params)]
    out[stage] = {
        "sharded": many["sharded"], "n_batch_leaves": many["n_batch_leaves"],
        "params_replicated": many["params_replicated"] and one["params_replicated"],
        "allclose": all(np.allclose(a, b, rtol=1e-4, atol=1e-5) for a, b in zip(one["params"], many["params"])),
        "max_abs_diff": max(float(np.max(np.abs(a - b))) for a, b in zip(one["params"], many["params"])),
        "max_abs_change": max(float(np.max(np.abs(a - b))) for a, b in zip(one["params"], init)),
        "loss": [one["loss"], many["loss"]],
        # Adam's step barely depends on the gradient's scale, so equal parameters do not show that the
        # devices' gradients are averaged (not summed): the gradient's norm does
        "grad_norm": [one["grad_norm"], many["grad_norm"]],
    }
print(json.dumps(out))
"""


def test_four_device_updates_equal_one_device(tiny):
    env = th.subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    p = subprocess.run([th.PYTHON, "-c", SCRIPT, tiny, json.dumps(th.SMALL)], env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-4000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4 and out["platform"] == "cpu"
    for stage in ("bc", "a2c"):
        r = out[stage]
        assert r["n_batch_leaves"] > 5, r
        assert r["sharded"], f"{stage}: a batch leaf is not split over the 4 devices"
        assert r["params_replicated"], f"{stage}: the updated parameters are not replicated"
        assert r["max_abs_change"] > 1e-4, f"{stage}: the updates changed nothing ({r})"
        assert r["allclose"], f"{stage}: 4 devices differ from 1 ({r})"
        assert abs(r["loss"][0] - r["loss"][1]) <= 1e-4 * (1 + abs(r["loss"][0])), r
        assert r["grad_norm"][0] > 0 and abs(r["grad_norm"][0] - r["grad_norm"][1]) <= 1e-4 * r["grad_norm"][0], r
