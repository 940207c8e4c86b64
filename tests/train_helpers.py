"""Helpers shared by the training-stage tests: the small configs, the fixture run, metrics, subprocesses.

The tests reuse a few configs on purpose: a jitted update is compiled once per distinct config
(the learning rate and the curriculum thresholds are constants of the program), and JAX's
persistent cache (tests/conftest.py) serves a second compile of the same program from disk.
"""

import json
import os
import sys

from mindjax.train.config import load_config
from mindjax.train.registry import STAGES

# the small agent and short windows / rollouts every training test uses
SMALL = {"agent.size": "small", "bc.window": 12, "a2c.max_actions": 12, "reinforce.max_actions": 12,
         "dagger.max_actions": 12, "dagger.window": 12}

# the fixture run (`mind_run` in conftest): every stage once, in order, logged at every update.
# The stages whose held-out quality the suite checks train long enough to show it
# (tests/test_learning.py): qa, bc and imagery on frozen inputs computed once (mindjax.train.cache,
# FIXTURE_CACHE), so that their updates cost little; the vae renders its frames (one per question
# per update), perception too (FIXTURE_PERCEPTION: 200 updates of 16 frames; 100 updates, or 40 of
# 4, leave its heads at the per-pixel constant's level on val frames).
RUN_STEPS = {"perception": 200, "vae": 300, "imagery": 200, "qa": 400, "bc": 200, "a2c": 6, "reinforce": 6,
             "dagger": 6}
RUN_LR = {"perception": 3e-3, "vae": 1e-3, "imagery": 3e-3, "qa": 3e-3, "bc": 3e-3, "a2c": 1e-3, "reinforce": 1e-3,
          "dagger": 1e-3}
RUN_BATCH = {"qa": 16, "vae": 16, "imagery": 16, "bc": 16}  # 4 frames or paths an update are too noisy to learn from
# the fixture's bc imitates whole expert paths: its first level lies beyond every path of the dataset
WHOLE_PATHS = 1000


def run_overrides(**extra):
    ov = dict(SMALL)
    for s in STAGES:
        ov[f"{s}.batch_size"] = RUN_BATCH.get(s, 4)
        ov[f"{s}.lr"] = RUN_LR[s]
        ov[f"{s}.log_every"] = 1
        ov[f"{s}.checkpoint_every"] = RUN_STEPS[s]
    # one mastery check at the end, against master_accuracy 1.0: the level stays where it started
    ov["bc.curriculum_start"] = WHOLE_PATHS
    ov["bc.master_accuracy"] = 1.0
    ov["bc.check_every"] = RUN_STEPS["bc"]
    # other tests train bc and imagery for a few updates: those read far fewer frames than a cache
    # of every path pose costs to build, so they render (tests/test_train_qa.py checks cached = rendered)
    ov["bc.cache"] = False
    ov["dagger.cache"] = False
    ov["imagery.cache"] = False
    # the plain beta-VAE: the learning tests' thresholds were measured with it (the free bits
    # themselves: tests/test_models_vae.py)
    ov["vae.free_bits"] = 0.0
    ov.update(extra)
    return ov


def run_config(variant="mind", **extra):
    return load_config(variant, overrides=run_overrides(**extra))


# what the fixture run adds: its 200 updates of bc and imagery read the cache of every path pose
FIXTURE_CACHE = {"bc.cache": True, "imagery.cache": True}
# the fixture's perception learns from 16 frames an update (other tests' brief perception runs keep 4)
FIXTURE_PERCEPTION = {"perception.batch_size": 16}


def fixture_config(**extra):
    return run_config("mind", **FIXTURE_CACHE, **FIXTURE_PERCEPTION, **extra)


# bc with a curriculum that advances at every check (shared by the curriculum and resume tests)
BC_CURRICULUM = {"bc.curriculum_start": 5, "bc.master_accuracy": 0.01, "bc.check_every": 2, "bc.checkpoint_every": 2}


def build_run(data, path, config, stages=STAGES, steps=None, init_from=None):
    from mindjax.train.loop import run_stage

    out = {}
    for s in stages:
        out[s] = run_stage(s, data, str(path), config, steps=(steps or RUN_STEPS)[s], quiet=True,
                           init_from=None if init_from is None else str(init_from))
    return out


def metrics(run, stage):
    path = os.path.join(str(run), "metrics.jsonl")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [r for r in map(json.loads, f) if r["stage"] == stage]


def summary(run):
    with open(os.path.join(str(run), "summary.json")) as f:
        return json.load(f)


def subprocess_env(**extra):
    """The environment of a child python: this checkout importable, CPU, the tests' compile cache."""
    env = dict(os.environ)
    root = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
    cache = os.path.abspath(os.environ.get("MINDJAX_JAX_CACHE", os.path.join(root, ".jax_cache")))
    env.update({"PYTHONPATH": root + os.pathsep + env.get("PYTHONPATH", ""), "JAX_PLATFORMS": "cpu",
                "MINDJAX_JAX_CACHE": cache, "JAX_COMPILATION_CACHE_DIR": cache,
                "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5"})
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


PYTHON = sys.executable
