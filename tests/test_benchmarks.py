"""Every script in benchmarks/ runs to the end on its smallest shapes and writes the JSON fields
its docstring documents: their names are a contract that outside checks read.

Each script runs as a user runs it, in a subprocess (tests/train_helpers.py: subprocess_env, so
the suite's compile cache serves it), with the smallest flags it takes: batch 1, one repeat, a
few steps, and the tiny dataset (the `tiny` fixture) where it takes --data. The JSON it prints
must be the JSON it writes to --json. Cost on a 2-core CPU shared with other work: with the
suite's compile cache warm about 120 s in all at load 3-4 (train_throughput 55 s, eval_throughput
26 s: tracing its many small programs, each of the others 6-12 s) and 170 s at load 5-6 (about
105 s of CPU either way); about 7.5 minutes cold, most of it compiling train_throughput's updates
(3 minutes) and the paper-size models (1.5 minutes). The two generation scripts add about 80 s
(their Demonstrator's compilation; generate_ab compiles it twice, the second from the cache).
The default run keeps the env_step, render and soak scripts' runs; the others (train_throughput
150 s on CI, map_navigator 90, eval_throughput 70, models 50, the generation scripts) are marked
slow: `pytest --slow`.
"""

import json
import math
import os
import subprocess

import pytest

import train_helpers as th

BENCHMARKS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks")


def run_benchmark(tmp_path, script, *flags, timeout=900) -> dict:
    """The JSON `benchmarks/<script>.py FLAGS --json FILE` writes, once it has exited 0 and printed
    the same JSON to stdout."""
    out = tmp_path / f"{script}.json"
    p = subprocess.run([th.PYTHON, os.path.join(BENCHMARKS, f"{script}.py"), *flags, "--json", str(out)],
                       cwd=tmp_path, env=th.subprocess_env(), capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{script} exited {p.returncode}:\n{p.stderr[-4000:]}"
    written = json.loads(out.read_text())
    assert json.loads(p.stdout) == written, f"{script}: stdout holds other than the JSON it wrote"
    return written


def positive(entry: dict, *names):
    """Each of `names` is in `entry`, a finite number above 0."""
    for name in names:
        assert name in entry, f"no field {name!r} in {sorted(entry)}"
        v = entry[name]
        assert isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0, (name, v)


def finite(entry: dict, *names):
    """Each of `names` is in `entry`, a finite number."""
    for name in names:
        assert name in entry, f"no field {name!r} in {sorted(entry)}"
        v = entry[name]
        assert isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), (name, v)


def test_env_step(tmp_path):
    r = run_benchmark(tmp_path, "env_step", "--batches", "1", "--steps", "2", "--repeats", "1")
    assert r["resolution"] == "64x64"
    positive(r, "compile_s")
    for field in ("steps_per_s", "ms_per_step", "physics_steps_per_s", "render_steps_per_s"):
        positive(r[field], "1")
    assert r["target"]["met"] is None  # the target's batch (64) was not run


@pytest.mark.slow
def test_eval_throughput(tmp_path, tiny):
    r = run_benchmark(tmp_path, "eval_throughput", "--data", tiny, "--batch", "1", "--limit", "1", "--repeats", "1")
    assert r["episodes"] > 0 and r["driver"] == "expert"  # episodes: the question's at each spawn level
    for name in ("lockstep", "stream"):
        s = r["settings"][name]
        assert s["batch"] == 1 and s["stream"] == (name == "stream") and len(s["times_s"]) == 1
        positive(s, "median_s", "episodes_per_s")
    positive(r, "speedup")
    assert r["same_metrics"] is True  # the expert is deterministic: both settings walk the same episodes


@pytest.mark.slow
def test_models(tmp_path):
    r = run_benchmark(tmp_path, "models", "--batch", "1", "--size", "16", "--repeats", "1")
    assert r["batch"] == 1 and r["image_size"] == 16
    assert set(r["models"]) == {"vae", "imagery", "perception", "question", "navigator", "pacman", "qa", "blindfold"}
    for m in r["models"].values():
        positive(m, "forward_ms", "forward_backward_ms", "compile_forward_s", "compile_forward_backward_s", "params")


def test_render(tmp_path):
    r = run_benchmark(tmp_path, "render", "--batch", "1", "--houses", "1", "--repeats", "1", "--resolutions", "16x16")
    assert set(r) == {"16x16"}
    e = r["16x16"]
    positive(e, "mindjax_fps", "mjx_ray_fps", "mj_multiray_fps", "ratio_vs_mjx_ray", "ratio_vs_mj_multiray", "boxes")
    finite(e, "max_depth_err_m")
    assert e["batch"] == 1 and e["max_depth_err_m"] >= 0


def test_soak(tmp_path):
    r = run_benchmark(tmp_path, "soak", "--houses", "1", "--actions", "2")
    finite(r, "min_clearance_m", "penetration_m", "forward_share")
    positive(r, "target_m", "seconds", "compile_s", "actions_per_s")
    assert r["actions"] == 2 and r["houses"] == 1 and r["steps_per_house"] == 2
    assert isinstance(r["met"], bool) and r["penetration_m"] >= 0
    assert set(r["worst"]) == {"house_seed", "action", "pose"}


@pytest.mark.slow
def test_generate_phases(tmp_path):
    r = run_benchmark(tmp_path, "generate_phases", "--preset", "tiny", "--houses", "2")
    assert r["houses"] == 2 and len(r["per_house"]) == 2 and r["steady_houses"] == 1
    for h in r["per_house"]:
        positive(h, "wall_s", "expert/search", "expert/replay", "render")
    positive(r, "steady_total_s", "steady_per_house_s", "first_house_s")
    assert sum(r["phases_share"].values()) == pytest.approx(1.0, abs=0.02)


@pytest.mark.slow
def test_generate_ab_against_this_checkout(tmp_path):
    # the base is this checkout itself: the two Demonstrators are the same code, so every house's
    # outputs must be bitwise equal (the field a real before/after comparison rests on)
    repo = os.path.join(BENCHMARKS, "..")
    r = run_benchmark(tmp_path, "generate_ab", repo, "--preset", "tiny", "--houses", "0-1")
    assert r["identical"] is True and r["houses"] == [0, 1]
    assert len(r["base_s"]) == len(r["this_s"]) == 2
    positive(r, "steady_median_base_s", "steady_median_this_s", "median_per_house_speedup", "total_speedup")


# the training benchmarks' smallest run: the small pacman agent at batch 1, 2-action rollouts; the
# cache on qa alone, the per-stage page on qa and a2c (their programs those of the cache and the
# a2c benchmarks: one per stage and config in a process, as in the loop)
TRAIN_FLAGS = ("--sizes", "small", "--variants", "pacman", "--batches", "1", "--breakdown-batches", "1",
               "--max-actions", "2", "--steps", "1", "--repeats", "1", "--cache-batches", "1", "--cache-stages", "qa",
               "--stage-batches", "1", "--stages", "qa", "a2c")

A2C_FIELDS = ("env_frames_per_s", "env_share", "ratio_vs_env_only", "ratio_vs_env_step_py",
              "update_s", "updates_per_s", "compile_s", "frames_per_update", "env_only_s", "env_only_steps_per_s",
              "env_step_py_s", "env_step_py_steps_per_s", "episode_length", "active_share",
              "active_env_frames_per_s", "loader_s")


@pytest.mark.slow
def test_train_throughput(tmp_path, tiny):
    r = run_benchmark(tmp_path, "train_throughput", "--data", tiny, *TRAIN_FLAGS)
    assert {"environment", "settings", "dataset", "notes", "total_s"} <= set(r)
    positive(r, "total_s")
    check_a2c(r)
    check_breakdown_and_bc(r)
    check_cache(r)
    check_stages(r)


def check_a2c(r):
    assert set(r["small"]) == {"a2c", "bc", "breakdown"} and r["a2c"] == {}  # the paper size was not asked for
    a = r["small"]["a2c"]["pacman"]["1"]
    positive(a, *A2C_FIELDS)
    # network_share is 1 - env_share: at this test's 2-step, batch-1 update the two timings are a few
    # milliseconds apart and one repeat each, so its sign is the host's noise, not a property of the code
    finite(a, "target_fields_s", "target_fields_mb", "return", "network_share")
    assert math.isclose(a["env_share"] + a["network_share"], 1.0, rel_tol=1e-9)
    assert a["frames_per_update"] == 2 and isinstance(a["goal_met"], bool) and isinstance(a["goal_met_vs_scan"], bool)
    assert math.isclose(a["ratio_vs_env_only"], a["env_share"], rel_tol=1e-9)  # both count B * T steps
    assert len(a["repeat_s"]) == len(a["env_only_repeat_s"]) == len(a["env_step_py_repeat_s"]) == 1
    e = r["env_only"]["1"]
    assert e["steps"] == 2 and e["batch"] == 1
    positive(e, "steps_per_s", "rollout_s", "ms_per_step", "scan_compile_s")
    positive(e["per_call"], "steps_per_s", "rollout_s", "ms_per_step", "compile_s")
    g = r["goal"]
    assert set(g["per_config"]) == {"small/pacman/1"} and g["ratio"] == pytest.approx(1 / 3)
    assert g["all_met"] == g["per_config"]["small/pacman/1"]["met"]


def check_breakdown_and_bc(r):
    d = r["small"]["breakdown"]["pacman"]["1"]
    positive(d, "update_s", "rollout_s", "rollout_share", "parts_sum_s")
    finite(d["measured_s"], "env_s", "rollout_networks_s", "loss_grad_adam_s")
    assert "planned_reward_s" not in d["measured_s"]  # pacman has no mental images
    assert set(d["per_step_ms"]) == {"env_step", "act", "perception", "answer"} == set(d["share_of_update"])
    positive(d["per_step_ms"], *d["per_step_ms"])
    assert d["parts_in_rollout"] == ["env_step", "act"]
    b = r["small"]["bc"]["pacman"]["1"]
    positive(b, "env_frames_per_s", "update_s", "updates_per_s", "compile_s", "frames_per_update", "window", "loader_s")
    assert b["frames_per_update"] == b["window"]  # batch 1


def check_cache(r):
    c = r["cache"]["small"]
    assert set(c) == {"qa"} and set(c["qa"]) == {"pacman"}
    q = c["qa"]["pacman"]["1"]
    for path in ("cached", "uncached"):
        positive(q[path], "updates_per_s", "frames_per_s", "update_s", "compile_s")
    positive(q["cached"], "cache_build_s", "cache_mb")
    positive(q, "speedup")
    assert r["cache_speedup"] == {"qa": q["speedup"]}


def check_stages(r):
    page = r["stages"]["small"]
    assert set(page) == {"qa", "a2c"}
    qa, a2c = page["qa"]["pacman"]["1"], page["a2c"]["pacman"]["1"]
    assert set(qa) == {"cached", "uncached"} and set(a2c) == {"update"}
    for s in (qa["cached"], qa["uncached"], a2c["update"]):
        positive(s, "updates_per_s", "frames_per_s", "update_s", "compile_s", "frames_per_update", "prepare_s")
        assert s["compiled_before"] is True  # the cache's and the a2c benchmark's programs
        finite(s["parts_s"], "render_s", "frozen_models_s", "trained_models_s", "optimiser_s", "other_s")
        assert set(s["share"]) == {"render", "frozen_models", "trained_models", "optimiser", "other"}
    assert qa["cached"]["parts_s"]["render_s"] == 0 and qa["uncached"]["frames_rendered_per_update"] > 0
    positive(a2c["update"]["parts_s"], "render_s")  # the env-only rollout of the same batch
    rows = r["stages_markdown"].splitlines()
    assert len(rows) == 5 and rows[2].startswith("| small | qa | pacman | 1 | cached |")


@pytest.mark.slow
def test_map_navigator(tmp_path, tiny, mind_run):
    r = run_benchmark(tmp_path, "map_navigator", "--data", tiny, "--run", mind_run, "--limit", "2", "--batch", "2",
                      "--max-actions", "8", "--levels", "0", "--headings", "random", "--segmentation", "true",
                      "--ceiling-candidates", "8", "--timing-repeats", "1")
    row = r["results"]["random/true"]
    assert row["T-10"]["n"] >= 1 and sum(e["valid"] for e in row["episodes"]) == row["T-10"]["n"]
    finite(row["T-10"], "success", "d_T", "d_0", "accuracy")
    positive(r["timing"], "env_step_s", "rollout_step_s", "rollout_over_env")
    assert r["timing"]["n_rollouts_timed"] == 1
    assert 0.0 < r["ceiling"]["mean_ceiling"] <= 1.0 and r["ceiling"]["n"] >= 1
