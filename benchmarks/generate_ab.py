"""Dataset generation before/after in one process: `process_house` with another checkout's
Demonstrator (and its expert) and with this one's, house after house, outputs compared bitwise.

    python benchmarks/generate_ab.py BASE_DIR [--preset small] [--houses 0-10] [--seed 0] [--json FILE]

BASE_DIR holds the other checkout's `mindjax/` (e.g. `git archive REV mindjax | tar -x -C DIR`);
its `mindjax/data/demonstrations.py` and `mindjax/sim/expert.py` are loaded under other module
names, the rest of mindjax (generate.py included) is this checkout's, so the comparison is of the
Demonstrator only. Each house is processed by both, the first of the pair alternating; the first
house (compilation) is left out of the statistics. Fields: identical (every house's outputs
bitwise equal), per-house seconds, their medians and totals, median_per_house_speedup and
total_speedup (base over this checkout).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np


def _load(name, path, replace=()):
    with open(path) as f:
        src = f.read()
    for old, new in replace:
        if old not in src:
            raise SystemExit(f"{path}: no {old!r} to point at the base checkout's module")
        src = src.replace(old, new)
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    module.__file__ = path
    sys.modules[name] = module
    exec(compile(src, path, "exec"), module.__dict__)  # noqa: S102 (the base checkout's own module)
    return module


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("base")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--houses", default="0-10", help="FIRST-LAST (inclusive)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from _common import environment, write_json

    from mindjax.data import generate as gen
    from mindjax.data import preset

    lo, hi = (int(x) for x in args.houses.split("-"))
    houses = list(range(lo, hi + 1))
    _load("base_expert", os.path.join(args.base, "mindjax", "sim", "expert.py"))
    base = _load("base_demonstrations", os.path.join(args.base, "mindjax", "data", "demonstrations.py"),
                 [("from mindjax.sim.expert import", "from base_expert import")])
    cfg = preset(args.preset)
    key = (cfg.frame_size, cfg.max_actions)
    demos = {"base": base.Demonstrator(gen.env_config(cfg), cfg.max_actions), "this": gen.demonstrator(cfg)}
    times = {k: [] for k in demos}
    identical = True
    for n, i in enumerate(houses):
        out = {}
        for k in ("base", "this") if n % 2 == 0 else ("this", "base"):
            gen._DEMO[key] = demos[k]
            t0 = time.perf_counter()
            out[k] = gen.process_house(cfg, args.seed, i)
            times[k].append(time.perf_counter() - t0)
        same = _same(out["base"], out["this"])
        identical &= same
        print(f"house {i}: base {times['base'][-1]:.2f} s  this {times['this'][-1]:.2f} s  identical {same}",
              file=sys.stderr, flush=True)
    gen._DEMO[key] = demos["this"]
    steady = {k: v[1:] or v for k, v in times.items()}
    write_json(args.json, {
        "preset": args.preset, "houses": houses, "seed": args.seed, "identical": bool(identical),
        "base_s": times["base"], "this_s": times["this"],
        "steady_median_base_s": float(np.median(steady["base"])),
        "steady_median_this_s": float(np.median(steady["this"])),
        "steady_total_base_s": float(sum(steady["base"])), "steady_total_this_s": float(sum(steady["this"])),
        "median_per_house_speedup": float(np.median(np.array(steady["base"]) / np.array(steady["this"]))),
        "total_speedup": float(sum(steady["base"]) / sum(steady["this"])), **environment()})


if __name__ == "__main__":
    main()
