"""Camera throughput: mindjax's ray caster against mjx.ray and stock mujoco.mj_multiRay.

    python benchmarks/render.py --json FILE [--batch 64] [--houses N] [--repeats R] [--resolutions 64x64,224x224]

Houses are the default procedural houses `generate_house(seed)`, seeds 0..houses-1
(houses defaults to batch; frame k of the batch shows house k mod houses), each
padded with `to_arrays(DEFAULT_MAX_BOXES)`, seen from random free poses (nav-grid cell centres,
random yaw, NumPy seed 0). A resolution is WIDTHxHEIGHT. Every renderer casts
the same rays, those of `camera_rays(pose, config)`; frames/s is the batch size
over the median wall time of `--repeats` calls, after a warm-up call (which
includes compilation, reported as *_compile_s).

- mindjax:       jax.jit(jax.vmap(render)) over the batch of houses and poses.
- mjx.ray:       the same rays through `mujoco.mjx.ray` (vmapped over each chunk of a
                 frame's pixels, lax.map over chunks and frames -- faster on CPU than
                 vmapping over the batch, and bounded in memory), on each house's MJX
                 model from `Physics().house_model`, data from `mjx.kinematics`; the
                 agent's body is excluded so it casts into the house only. Above 64x64
                 it is timed on the first `--mjx-frames-large` frames of the batch
                 (frames/s is per frame; reported as mjx_ray_frames).
- mj_multiRay:   stock MuJoCo on `House.to_mjcf()`, one thread, a Python loop over the
                 frames with preallocated output arrays.

The JSON (also printed to stdout) holds one object per resolution ("64x64", "224x224")
with the fields outside checks read: mindjax_fps, mjx_ray_fps, mj_multiray_fps,
ratio_vs_mjx_ray and ratio_vs_mj_multiray (mindjax over each), max_depth_err_m (the
largest |depth - mj_multiRay dist| over the pixels where both hit), boxes (mean boxes
per house of the batch) and batch; the other fields are extras (times, compile seconds,
agreement rates, versions, device).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

with contextlib.redirect_stdout(sys.stderr):  # mujoco.mjx prints warp import notices to stdout
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from mujoco import mjx

    from mindjax.scenes.generator import generate_house
    from mindjax.sim.camera import SEG_CEILING, SEG_FLOOR, SEG_VOID, CameraConfig, camera_rays, render
    from mindjax.sim.physics import Physics, PhysicsConfig

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, median_seconds, write_json  # noqa: E402

MAX_BOXES = PhysicsConfig().max_boxes  # 128
RAYS_PER_STEP = 4096  # mjx.ray: rays vmapped together in one lax.map step (fastest on CPU, bounded memory)


def parse_resolutions(text: str) -> list[tuple[str, int, int]]:
    out = []
    for item in text.split(","):
        item = item.strip().lower()
        try:
            w, h = (int(v) for v in item.split("x"))
        except ValueError:
            raise SystemExit(f"--resolutions: expected WIDTHxHEIGHT[,WIDTHxHEIGHT...], got {item!r}")
        if w <= 0 or h <= 0:
            raise SystemExit(f"--resolutions: sizes must be positive, got {item!r}")
        out.append((f"{w}x{h}", w, h))
    return out


def free_poses(houses, batch: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = []
    for k in range(batch):
        h = houses[k % len(houses)]
        xy = h.free_points()
        x, y = xy[rng.integers(len(xy))]
        poses.append([x, y, rng.uniform(-np.pi, np.pi)])
    return np.asarray(poses, np.float32)


def _largest_divisor_at_most(n: int, cap: int) -> int:
    return max(d for d in range(1, min(n, cap) + 1) if n % d == 0)


def _block(tree):
    return jax.tree.map(lambda a: a.block_until_ready(), tree)


def _timed(fn, repeats):
    """(compile+first-call seconds, median seconds, all times) of a jitted no-argument call."""
    t0 = time.perf_counter()
    out = _block(fn())
    first = time.perf_counter() - t0
    med, times = median_seconds(lambda: _block(fn()), repeats)
    return out, first, med, times


def bench_mindjax(cfg, scenes, poses, repeats):
    f = jax.jit(jax.vmap(lambda s, p: render(s, p, cfg)))
    return _timed(lambda: f(scenes, poses), repeats)


def bench_mjx_ray(cfg, physics, scenes, poses, repeats):
    agent = mujoco.mj_name2id(physics.mj_model, mujoco.mjtObj.mjOBJ_BODY, "agent")
    model, in_axes = physics.batched_house_model(scenes)
    d0 = mjx.make_data(physics.model)
    data = jax.jit(jax.vmap(lambda m, p: mjx.kinematics(m, d0.replace(qpos=p)), in_axes=(in_axes, 0)))(model, poses)
    n_pix = cfg.width * cfg.height
    chunk = _largest_divisor_at_most(n_pix, RAYS_PER_STEP)
    batch = poses.shape[0]

    def frame(m, d, pose):
        origin, dirs = camera_rays(pose, cfg)
        cast = jax.vmap(lambda vec: mjx.ray(m, d, origin, vec, (), True, agent))
        dist, gid = jax.lax.map(cast, dirs.reshape(n_pix // chunk, chunk, 3))
        return dist.reshape(cfg.height, cfg.width), gid.reshape(cfg.height, cfg.width)

    @jax.jit
    def frames(scenes, data, poses):
        def one(k):
            take = lambda a: a[k]  # noqa: E731
            return frame(physics.house_model(jax.tree.map(take, scenes)), jax.tree.map(take, data), poses[k])

        return jax.lax.map(one, jnp.arange(batch))

    return _timed(lambda: frames(scenes, data, poses), repeats), chunk


def bench_mj_multiray(houses_b, origins, dirs, repeats):
    """One thread, a Python loop over the frames; returns (geomid, dist, median s, times)."""
    models = []
    for h in houses_b:
        m = mujoco.MjModel.from_xml_string(h.to_mjcf())
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        models.append((m, d))
    batch = dirs.shape[0]
    pnt = np.ascontiguousarray(origins, np.float64)
    vec = np.ascontiguousarray(dirs.reshape(batch, -1), np.float64)
    n = vec.shape[1] // 3
    geomid = np.empty((batch, n), np.int32)
    dist = np.empty((batch, n), np.float64)

    def run():
        for k in range(batch):
            m, d = models[k]
            mujoco.mj_multiRay(m, d, pnt[k], vec[k], None, 1, -1, geomid[k], dist[k], None, n, 1e6)

    run()  # warm-up
    med, times = median_seconds(run, repeats)
    return geomid.copy(), dist.copy(), med, times


def mj_segmentation(houses_b, geomid):
    """mj_multiRay geom ids -> camera segmentation codes (box_<i> -> i, floor -1, ceiling -2, none -3)."""
    out = np.full(geomid.shape, SEG_VOID, np.int32)
    for k, h in enumerate(houses_b):
        m = mujoco.MjModel.from_xml_string(h.to_mjcf())
        lut = np.full(m.ngeom + 1, SEG_VOID, np.int32)
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
            lut[g] = SEG_FLOOR if name == "floor" else SEG_CEILING if name == "ceiling" else int(name[4:])
        out[k] = lut[geomid[k]]
    return out


def run_resolution(key, w, h, houses, scenes, poses, args, physics):
    cfg = CameraConfig(width=w, height=h)
    batch = poses.shape[0]
    houses_b = [houses[k % len(houses)] for k in range(batch)]
    log = lambda *a: print(f"[{key}]", *a, file=sys.stderr, flush=True)  # noqa: E731

    frames, mj_first, mj_med, mj_times = bench_mindjax(cfg, scenes, jnp.asarray(poses), args.repeats)
    mindjax_fps = batch / mj_med
    log(f"mindjax {mindjax_fps:.1f} frames/s (first call {mj_first:.2f} s)")

    origins, dirs = jax.device_get(jax.jit(jax.vmap(lambda p: camera_rays(p, cfg)))(jnp.asarray(poses)))
    geomid, dist, mr_med, mr_times = bench_mj_multiray(houses_b, origins, dirs, args.repeats)
    multiray_fps = batch / mr_med
    log(f"mj_multiRay {multiray_fps:.1f} frames/s")

    n_mjx = batch if w * h <= 64 * 64 else min(batch, args.mjx_frames_large)
    sub = jax.tree.map(lambda a: a[:n_mjx], scenes)
    (mjx_out, mjx_first, mjx_med, mjx_times), chunk = bench_mjx_ray(
        cfg, physics, sub, jnp.asarray(poses[:n_mjx]), args.repeats)
    mjx_fps = n_mjx / mjx_med
    log(f"mjx.ray {mjx_fps:.1f} frames/s on {n_mjx} frames (first call {mjx_first:.2f} s)")

    depth = np.asarray(frames.depth).reshape(batch, -1).astype(np.float64)
    seg = np.asarray(frames.segmentation).reshape(batch, -1)
    both = (geomid >= 0) & (seg != SEG_VOID)
    err = np.abs(depth - dist)
    ref_seg = mj_segmentation(houses_b, geomid)

    mjx_dist, mjx_gid = (np.asarray(a).reshape(n_mjx, -1) for a in jax.device_get(mjx_out))
    mjx_both = (mjx_gid >= 0) & (geomid[:n_mjx] >= 0)
    mjx_err = np.abs(mjx_dist.astype(np.float64) - dist[:n_mjx])

    return {
        "mindjax_fps": round(mindjax_fps, 2),
        "mjx_ray_fps": round(mjx_fps, 2),
        "mj_multiray_fps": round(multiray_fps, 2),
        "ratio_vs_mjx_ray": round(mindjax_fps / mjx_fps, 2),
        "ratio_vs_mj_multiray": round(mindjax_fps / multiray_fps, 2),
        "max_depth_err_m": float(err[both].max()) if both.any() else None,
        "boxes": round(float(np.mean([hh.n_boxes for hh in houses_b])), 2),
        "batch": batch,
        # extras
        "width": w,
        "height": h,
        "houses": len(houses),
        "repeats": args.repeats,
        "mjx_ray_frames": n_mjx,
        "mjx_ray_rays_per_step": chunk,
        "mindjax_compile_s": round(mj_first, 3),
        "mjx_ray_compile_s": round(mjx_first, 3),
        "mindjax_times_s": [round(t, 5) for t in mj_times],
        "mjx_ray_times_s": [round(t, 5) for t in mjx_times],
        "mj_multiray_times_s": [round(t, 5) for t in mr_times],
        "segmentation_agreement": round(float(np.mean(seg == ref_seg)), 6),
        "depth_within_1mm": round(float(np.mean(err[both] <= 1e-3)), 6) if both.any() else None,
        "mjx_ray_max_depth_err_m": float(mjx_err[mjx_both].max()) if mjx_both.any() else None,
        "max_boxes": MAX_BOXES,
        **environment(),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", metavar="FILE", help="write the results here (also printed to stdout)")
    p.add_argument("--batch", type=int, default=64, help="frames per batch (default 64)")
    p.add_argument("--houses", type=int, default=None, help="distinct houses, seeds 0..N-1 (default: batch)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per renderer; the median counts (default 5)")
    p.add_argument("--resolutions", default="64x64,224x224", help="WIDTHxHEIGHT list (default 64x64,224x224)")
    p.add_argument("--mjx-frames-large", type=int, default=8,
                   help="frames mjx.ray is timed on above 64x64 (default 8; it is slow there)")
    args = p.parse_args(argv)
    if args.batch <= 0 or args.repeats <= 0 or args.mjx_frames_large <= 0:
        p.error("--batch, --repeats and --mjx-frames-large must be positive")
    n_houses = args.batch if args.houses is None else args.houses
    if n_houses <= 0:
        p.error("--houses must be positive")
    resolutions = parse_resolutions(args.resolutions)

    t0 = time.perf_counter()
    houses = [generate_house(s) for s in range(n_houses)]
    arrays = [h.to_arrays(MAX_BOXES) for h in houses]
    scenes = jax.tree.map(lambda *x: jnp.stack(x), *[arrays[k % n_houses] for k in range(args.batch)])
    poses = free_poses(houses, args.batch)
    physics = Physics(PhysicsConfig(max_boxes=MAX_BOXES))
    print(f"{n_houses} houses ready in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)

    result = {}
    for key, w, h in resolutions:
        result[key] = run_resolution(key, w, h, houses, scenes, poses, args, physics)
    write_json(args.json, result)
    print(f"total {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return result


if __name__ == "__main__":
    main()
