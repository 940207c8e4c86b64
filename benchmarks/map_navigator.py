"""The map navigator (`mindjax.sim.mapping`) on a dataset's held-out questions: success, d_T and QA
at T-10/30/50, both spawn-heading protocols, both segmentation sources; the rule's ceiling; and
its rollout's speed beside the env's.

    python benchmarks/map_navigator.py --data DIR --run RUN [--limit 80] [--batch 16] [--json FILE]

RUN is a run folder with trained perception and QA models (`mindjax.eval.evaluate.load_agent`).
The rows are `mindjax eval`'s map drivers (`evaluate(..., driver="map" | "map-truth")`,
`mindjax.eval.map_driver`): the predicted segmentation is the run's perception CNN's argmax, the
answer its QA model on the last five frames' features; spawns, headings and metrics are the
evaluation's. --set overrides a `MapConfig` field.

The ceiling: the dataset draws a question's viewpoint at random among the cells its rule accepts
(free, in the referent's room, 0.4-2.5 m from its footprint, the referent(s) covering at least
target_visible of the frame; `mindjax.data.generate`), so a navigator that picks one cell by the
rule, however good its map, succeeds only where the draw fell within the radius of its pick. Per
question, from the true house: V, the accepted cells (visibility rendered for up to
--ceiling-candidates of the candidates), `ceiling` = max over p in V of the share of V within the
radius of p (the best any deterministic pick does), and `density_rule` = that share for the pick the
navigator's rule makes on the true map (the densest cell of the 0.4-2.5 m band without the room and
visibility tests it cannot make). Their means are the expected success of an ideal rule-follower
that reaches its pick.

Timing: the rollout's seconds per step (a whole jitted rollout of --batch T-30 episodes over
max_actions steps, divided by max_actions, median of --timing-repeats rollouts after the first,
which compiles) beside `jax.jit(jax.vmap(env.step))` alone at the same batch (median of 20 steps),
in the same process, on the same machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402


def _houses(split, house_config, houses):
    from mindjax.scenes.generator import generate_house

    return {int(h): generate_house(int(split.house_seed[h]), house_config) for h in houses}


def ceiling(ds, split_name, qidx, houses, n_candidates: int, radius: float, seed: int = 0, keep=None) -> list[dict]:
    """Per question of `qidx`: the rule's accepted cells V and what a pick among them can reach
    (the module docstring)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mindjax.data.storage import SCENE_FIELDS
    from mindjax.data.generate import _footprint_distance
    from mindjax.scenes.arrays import SceneArrays
    from mindjax.sim.camera import CameraConfig, render

    cfg, sp = ds.config, ds[split_name]
    q = sp.questions
    cam = CameraConfig(width=cfg.frame_size, height=cfg.frame_size)
    turn = np.deg2rad(9.0)
    frac = jax.jit(jax.vmap(lambda s, p, a, b: _fractions(render(s, p, cam).segmentation, s.box_object, a, b),
                            in_axes=(None, 0, None, None)))
    rng = np.random.default_rng(seed)
    out = []
    for qi in qidx:
        h = int(q["house"][qi])
        house = houses[h]
        scene = SceneArrays(**{f: jnp.asarray(sp.scenes[f][h]) for f in SCENE_FIELDS})
        free = np.asarray(sp.scenes["free"][h])
        origin, cell = np.asarray(sp.scenes["grid_origin"][h]), float(sp.scenes["cell_size"][h])
        centers = (origin + (np.argwhere(free) + 0.5) * cell).astype(np.float32)
        tg = (int(q["referent"][qi]),) + ((int(q["subject"][qi]),) if q["subject"][qi] >= 0 else ())
        boxes = [house.objects[o].aabb for o in tg]
        d = np.min([_footprint_distance(centers, b) for b in boxes], axis=0)
        x0, y0, x1, y1 = house.rooms[house.objects[tg[0]].room].rect
        inside = np.minimum(np.minimum(centers[:, 0] - x0, x1 - centers[:, 0]),
                            np.minimum(centers[:, 1] - y0, y1 - centers[:, 1])) >= cfg.success_radius
        band = (d >= cfg.view_range[0]) & (d <= cfg.view_range[1])
        near = np.flatnonzero(band & inside)
        pick = near if len(near) <= n_candidates else np.sort(rng.choice(near, n_candidates, replace=False))
        look = np.mean([[(b[0] + b[3]) / 2, (b[1] + b[4]) / 2] for b in boxes], axis=0)
        c = centers[pick]
        yaw = np.round(np.arctan2(look[1] - c[:, 1], look[0] - c[:, 0]) / turn) * turn
        poses = np.column_stack([c, yaw]).astype(np.float32)
        a, b = tg[0], tg[1] if len(tg) > 1 else -1
        fr = np.asarray(frac(scene, jnp.asarray(poses), a, b)) if len(poses) else np.zeros((0, 2))
        need = fr.min(1) if b >= 0 else fr[:, 0]
        good = c[need >= cfg.target_visible] if len(c) else c
        if len(good) == 0 and len(c) and need.max() >= cfg.min_visible:
            good = c[[int(np.argmax(need))]]
        row = {"question": int(qi), "n_band": int(band.sum()), "n_accepted": int(len(good))}
        if len(good):
            within = np.linalg.norm(good[:, None] - good[None], axis=-1) <= radius
            row["ceiling"] = float(within.mean(1).max())
            # the navigator's rule on the true map: the densest cell of the band (no room, no visibility)
            bc = centers[band]
            dens = (np.linalg.norm(bc[:, None] - bc[None], axis=-1) <= radius).sum(1)
            p = bc[int(np.argmax(dens))]
            row["density_rule"] = float((np.linalg.norm(good - p, axis=-1) <= radius).mean())
            # the same with the room test (the navigator's line of sight stands in for it) and the
            # apparent size test of `mindjax.sim.mapping.apparent_fraction` on the true boxes
            lo = np.min([[b[0], b[1], b[2]] for b in boxes], 0)
            hi = np.max([[b[3], b[4], b[5]] for b in boxes], 0)
            cand = centers[band & inside]
            fr_est = _apparent(cand, lo, hi, cam)
            for name, sel in (("room_rule", np.ones(len(cand), bool)), ("visible_rule", fr_est >= cfg.target_visible)):
                cs = cand[sel] if sel.any() else cand
                dens = (np.linalg.norm(cs[:, None] - cs[None], axis=-1) <= radius).sum(1)
                p = cs[int(np.argmax(dens))]
                row[name] = float((np.linalg.norm(good - p, axis=-1) <= radius).mean())
            if keep is not None:  # the sets themselves, for a caller comparing other picks
                keep.append(dict(good=good, cand=cand, d=d[band & inside], fr_est=fr_est))
            row["viewpoint_to_accepted_m"] = float(np.min(np.linalg.norm(good - q["target_pose"][qi][:2], axis=-1)))
        out.append(row)
    return out


def _apparent(cells, lo, hi, cam):
    """NumPy twin of `mindjax.sim.mapping.apparent_fraction` for an object box lo..hi (3,)."""
    import jax.numpy as jnp
    import numpy as np

    from mindjax.sim import mapping as M

    return np.asarray(M.apparent_fraction(jnp.asarray(cells), jnp.asarray(lo), jnp.asarray(hi), cam))


def _field(cls, text: str):
    """(name, value) of a FIELD=VALUE override of dataclass `cls`, the value of the field's type."""
    name, _, value = text.partition("=")
    default = getattr(cls(), name, None)
    if default is None:
        raise SystemExit(f"--set: {cls.__name__} has no field {name!r}")
    if isinstance(default, bool):
        return name, value.lower() in ("1", "true", "yes")
    if isinstance(default, tuple):
        return name, tuple(type(default[0])(v) for v in value.split(","))
    return name, type(default)(value)


def _fractions(seg, box_object, a, b):
    import jax.numpy as jnp

    obj = jnp.where(seg >= 0, box_object[jnp.clip(seg, 0, box_object.shape[0] - 1)], -1)
    return jnp.stack([jnp.mean(obj == a), jnp.where(b >= 0, jnp.mean(obj == b), 0.0)])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--run", required=True, help="run folder with trained perception and qa models")
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=80)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--max-actions", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--success-radius", type=float, default=0.5)
    ap.add_argument("--levels", default="0,1,2")
    ap.add_argument("--headings", default="expert,random")
    ap.add_argument("--segmentation", default="true,predicted")
    ap.add_argument("--ceiling-candidates", type=int, default=192)
    ap.add_argument("--skip-ceiling", action="store_true")
    ap.add_argument("--only-ceiling", action="store_true", help="the ceiling alone (no rollouts)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a MapConfig field to override (repeatable), e.g. --set unknown_free=false")
    ap.add_argument("--timing-repeats", type=int, default=3, help="timed rollouts after the compiling one")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import numpy as np

    from mindjax.data.loader import Loader
    from mindjax.data.spawns import SPAWN_LEVELS
    from mindjax.data.storage import load_dataset
    from mindjax.eval.evaluate import evaluate, evaluated_questions, load_agent
    from mindjax.sim import mapping as M
    from mindjax.sim.camera import CameraConfig
    from mindjax.sim.env import EnvConfig, EQAEnv

    ds = load_dataset(args.data)
    sp = ds[args.split]
    q = sp.questions
    loader = Loader(ds, args.split, args.batch, target_fields=True)
    qidx = evaluated_questions(loader.indices, args.limit)
    agent, params, _ = load_agent(args.run, need_navigator=False)
    s = agent.config.image_size
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=s, height=s), max_actions=args.max_actions))
    cfg = M.MapConfig(**dict(_field(M.MapConfig, kv) for kv in args.set))
    levels = tuple(int(v) for v in args.levels.split(","))
    drivers = {"true": "map-truth", "predicted": "map"}

    results = {}
    for heading in ([] if args.only_ceiling else args.headings.split(",")):
        for seg in args.segmentation.split(","):
            res = evaluate(agent, params, ds, args.split, max_actions=args.max_actions, batch_size=args.batch,
                           seed=args.seed, driver=drivers[seg], levels=levels, limit=args.limit,
                           success_radius=args.success_radius, spawn_heading=heading, map_config=cfg)
            keep = ("n", "success", "d_T", "d_0", "d_min", "stop", "oracle_success", "spl", "episode_length",
                    "accuracy")
            names = [SPAWN_LEVELS[v] for v in levels]
            results[f"{heading}/{seg}"] = {lvn: {k: res["aggregate"][lvn].get(k) for k in keep}
                                           for lvn in (*names, "all")}
            # every episode as `mindjax eval` writes it, so that `mindjax.eval.intervals` pairs it
            # with any other evaluation of the same questions (episode_arrays)
            results[f"{heading}/{seg}"]["episodes"] = res["episodes"]
            C.log(f"{heading} {seg}: success " + " / ".join(
                f"{res['aggregate'][lv]['success']:.2f}" for lv in names))

    timing = {} if args.only_ceiling else _timing(env, agent, params, ds, loader, qidx, q, args, cfg)
    houses = _houses(sp, ds.config.house_config, np.unique(q["house"][qidx])) if not args.skip_ceiling else {}
    out = {"data": args.data, "run": args.run, "split": args.split, "questions": [int(v) for v in qidx],
           "max_actions": args.max_actions, "success_radius": args.success_radius, "seed": args.seed,
           "map_config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}, "results": results,
           "timing": timing, "environment": C.environment()}
    if not args.skip_ceiling:
        rows = ceiling(ds, args.split, qidx, houses, args.ceiling_candidates, args.success_radius)
        have = [r for r in rows if "ceiling" in r]
        out["ceiling"] = {"mean_ceiling": float(np.mean([r["ceiling"] for r in have])),
                          "mean_density_rule": float(np.mean([r["density_rule"] for r in have])),
                          "mean_room_rule": float(np.mean([r["room_rule"] for r in have])),
                          "mean_visible_rule": float(np.mean([r["visible_rule"] for r in have])),
                          "n": len(have), "n_no_accepted": len(rows) - len(have),
                          "median_viewpoint_to_accepted_m": float(np.median([r["viewpoint_to_accepted_m"]
                                                                             for r in have])),
                          "questions": rows}
    C.write_json(args.json, out)
    return out


def _timing(env, agent, params, ds, loader, qidx, q, args, cfg) -> dict:
    """One batch of T-30 episodes (T-10 if none has one): the map navigator's whole jitted rollout (true segmentation; the
    perception model runs for the answerer's features), divided by its steps, beside
    `jax.jit(jax.vmap(env.step))` alone at the same batch; medians, the first (compiling) call apart."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mindjax.eval.map_driver import map_inputs
    from mindjax.sim import mapping as M
    from mindjax.sim.env import Episode
    from mindjax.train.episodes import spawn_episodes

    lv = 1 if q["spawn_valid"][qidx, 1].any() else 0  # T-30, or T-10 where no question has a T-30 spawn
    idx = qidx[q["spawn_valid"][qidx, lv]][:args.batch]
    pad = np.r_[idx, np.resize(idx, args.batch - len(idx))].astype(np.int32)
    eps = spawn_episodes(loader.batch(pad), jnp.full((args.batch,), lv, jnp.int32))
    ep = Episode(eps.start_pose, eps.target_xy, eps.distance)
    tc, bc = map_inputs(ds, args.split, pad)
    roll = []
    for r in range(1 + args.timing_repeats):
        t0 = time.perf_counter()
        C.block(M.map_rollout(env, eps.scene, ep, jnp.asarray(tc), jnp.asarray(bc), jax.random.key(r), cfg, "true",
                              agent.perception, params["perception"]))
        roll.append((time.perf_counter() - t0) / args.max_actions)
    st = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), args.batch), eps.scene, ep)
    step = jax.jit(jax.vmap(env.step))
    acts = jnp.asarray(np.random.default_rng(0).integers(0, 3, (21, args.batch)), jnp.int32)
    st = C.block(step(st, acts[0]))
    env_times = []
    for a in acts[1:]:
        t0 = time.perf_counter()
        st = C.block(step(st, a))
        env_times.append(time.perf_counter() - t0)
    out = dict(batch=args.batch, env_step_s=statistics.median(env_times), rollout_step_s=statistics.median(roll[1:]),
               rollout_first_call_s_per_step=roll[0], n_rollouts_timed=len(roll) - 1)
    out["rollout_over_env"] = out["rollout_step_s"] / out["env_step_s"]
    return out


if __name__ == "__main__":
    main()
