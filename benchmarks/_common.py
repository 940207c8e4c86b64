"""Shared helpers of the benchmarks: timing by median, the machine in words, JSON output, the
tiny preset they run on without --data, comma-separated integer flags."""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import tempfile
import time

# the tiny preset (seed 0) a benchmark without --data runs on: generated once, shared by the benchmarks
BENCH_DATA = os.path.join(os.path.expanduser("~"), ".cache", "mindjax", "bench-data-tiny")


def log(msg: str) -> None:
    """A progress line on stderr (stdout holds the JSON alone)."""
    print(msg, file=sys.stderr, flush=True)


def block(tree):
    """`tree` once every array in it is computed: what a timed call ends with."""
    import jax

    jax.block_until_ready(tree)
    return tree


def parse_ints(values, flag: str, allow_empty: bool = True) -> list[int]:
    """The positive integers of `values` (strings, each one or several comma-separated), sorted,
    each once; SystemExit naming `flag` otherwise."""
    text = " ".join(map(str, values))
    try:
        out = [int(v) for item in values for v in str(item).split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"{flag}: expected positive integers, got {text!r}")
    if any(b <= 0 for b in out) or not (out or allow_empty):
        raise SystemExit(f"{flag}: expected positive integers, got {text!r}")
    return sorted(set(out))


def bench_data(path: str | None = None):
    """(the dataset, its folder, whether it was generated now): the one at `path`, or without it
    the tiny preset in BENCH_DATA, generated there the first time (two to four minutes on 2 cores)
    and again when it cannot be loaded (an older format, a damaged copy); in a temporary folder
    when BENCH_DATA cannot be written."""
    from mindjax.data.config import preset
    from mindjax.data.generate import generate
    from mindjax.data.storage import load_dataset

    if path:
        return load_dataset(path), path, False
    try:
        return load_dataset(BENCH_DATA), BENCH_DATA, False
    except Exception as e:
        stale = os.path.exists(BENCH_DATA)
        if stale:  # the benchmarks' own copy: made again
            log(f"note: {BENCH_DATA} cannot be used ({e}); generating it again")
    t0 = time.perf_counter()
    log(f"no --data: generating the tiny preset into {BENCH_DATA} (two to four minutes on 2 cores)")
    try:
        os.makedirs(os.path.dirname(BENCH_DATA), exist_ok=True)
        generate(BENCH_DATA, preset("tiny"), seed=0, workers=2, progress=False, overwrite=stale)
        out = BENCH_DATA
    except (FileExistsError, OSError) as e:
        out = tempfile.mkdtemp(prefix="mindjax-bench-tiny-")
        log(f"note: cannot use {BENCH_DATA} ({e}); generating into {out}")
        generate(out, preset("tiny"), seed=0, workers=2, overwrite=True, progress=False)
    log(f"dataset generated in {time.perf_counter() - t0:.0f} s")
    return load_dataset(out), out, True


def median_seconds(fn, repeats: int) -> tuple[float, list[float]]:
    """Median wall time of `fn()` over `repeats` calls (warm it up first); also every time."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def environment() -> dict:
    """Versions and the device the numbers were taken on."""
    import jax
    import mujoco

    dev = jax.devices()[0]
    kind = f"cpu ({os.cpu_count()} cores)" if dev.platform == "cpu" else f"{dev.platform}: {dev.device_kind}"
    return {
        "device": kind,
        "jax_version": jax.__version__,
        "mujoco_version": mujoco.__version__,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }


def write_json(path: str | None, result) -> str:
    """Write `result` to `path` (atomically, when given) and print it to stdout; returns the text."""
    text = json.dumps(result, indent=2, sort_keys=False)
    if path:
        tmp = f"{path}.tmp"
        with open(tmp, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, path)
    print(text, flush=True)
    return text
