"""Shared helpers of the benchmarks: timing by median, the machine in words, JSON output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time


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
