"""Evaluation throughput: episodes/s of `mindjax.eval.evaluate` as the experiments run it (the
episodes stream through B slots, each starting the next episode once its own has ended) against
the lockstep loop it replaced (batches of B stepped until their longest episode has ended), side
by side in one process.

    python benchmarks/eval_throughput.py [--data DIR] [--run RUN] [--driver expert] [--batch 16] [--limit N]
                                         [--repeats 3] [--json FILE]

Without --run it evaluates the small MIND agent's fresh parameters behind a scripted driver (the
expert by default: deterministic, so the two settings must give the same per-episode metrics, and
`same_metrics` says whether they did); with --run, that run's navigator (`--driver agent`). Without
--data (or --run) it generates the tiny preset into ~/.cache/mindjax/bench-data-tiny once (two to
four minutes on 2 cores), the folder benchmarks/train_throughput.py reads it from too.
Each setting is compiled and run once before its R timed repeats; repeats alternate between the
settings, and `speedup` is the ratio of their median wall times.

JSON: episodes, settings {name: {"batch", "stream", "median_s", "episodes_per_s", "times_s"}},
speedup, same_metrics (None for a driver with randomness), and the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

with contextlib.redirect_stdout(sys.stderr):  # mujoco.mjx prints warp import notices to stdout
    import jax
    import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import bench_data, environment, write_json  # noqa: E402

SETTINGS = {"lockstep": False, "stream": True}


def main(argv=None) -> dict:
    import time

    from mindjax.cli import enable_compilation_cache
    from mindjax.eval.evaluate import evaluate, load_agent

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None, help="dataset folder (default: the tiny preset, generated once)")
    ap.add_argument("--run", default=None, help="a trained run whose navigator to evaluate")
    ap.add_argument("--driver", default=None, choices=["agent", "expert", "random", "forward"],
                    help="default: agent with --run, else expert")
    ap.add_argument("--split", default="test")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=16, help="episodes in lockstep, and the stream's slots")
    ap.add_argument("--limit", type=int, default=None, help="N of the split's questions, evenly spaced (default: all)")
    ap.add_argument("--json", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        raise SystemExit("--repeats must be positive")
    enable_compilation_cache()
    driver = args.driver or ("agent" if args.run else "expert")
    if args.run:
        agent, params, info = load_agent(args.run, need_navigator=driver == "agent")
        data = args.data or info["data"]
    else:
        from mindjax.train.agent import Agent
        from mindjax.train.config import load_config

        if driver == "agent":
            raise SystemExit("--driver agent needs --run (a trained navigator)")
        agent = Agent(load_config("mind", size="small").agent)
        params, data = agent.init(jax.random.key(0)), args.data
    ds = bench_data(data)[0]

    def once(stream):
        return evaluate(agent, params, ds, args.split, batch_size=args.batch, driver=driver, stream=stream,
                        limit=args.limit)

    results = {name: once(cfg) for name, cfg in SETTINGS.items()}  # compile and warm up
    times = {name: [] for name in SETTINGS}
    for _ in range(args.repeats):
        for name, cfg in SETTINGS.items():
            t0 = time.perf_counter()
            once(cfg)
            times[name].append(time.perf_counter() - t0)
    n = len(next(iter(results.values()))["episodes"])
    out = {"episodes": n, "driver": driver, "run": args.run, "settings": {}}
    for name, stream in SETTINGS.items():
        med = float(np.median(times[name]))
        out["settings"][name] = {"batch": args.batch, "stream": stream, "median_s": med,
                                 "episodes_per_s": n / med, "times_s": times[name]}
    base, new = (out["settings"][k]["median_s"] for k in SETTINGS)
    out["speedup"] = base / new
    if driver == "random":
        out["same_metrics"] = None  # its actions are drawn per batch: other batches, other walks
    else:
        a, b = (results[k]["episodes"] for k in SETTINGS)
        out["same_metrics"] = all(abs(x[m] - y[m]) < 1e-4 for x, y in zip(a, b) if x["valid"]
                                  for m in ("d_T", "d_min", "success", "spl", "episode_length", "accuracy"))
    out.update(environment())
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
