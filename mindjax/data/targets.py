"""The geodesic distance field to each question's target, solved once per split and reused.

    fields = target_fields(ds["train"])      # TargetFields, kept on the split (solved on first use)
    dist = fields.gather(question_index)     # (B, G, G) float32 NumPy: distance_field(...).dist

Every episode of a rollout (a2c, reinforce, dagger, evaluation) starts from its target's distance
field (`mindjax.sim.env.Episode.distance`): the env reads r_p and d_T from it, the corrective
walker its labels. Solving it (`mindjax.scenes.navigation.distance_field`, a Bellman-Ford
relaxation over the house's grid, about as many sweeps as the farthest free cell is cells away)
takes ~6 ms a question on 2 CPU cores: about a fifth of a small MIND a2c update at batch 16
when every update solved its batch's fields again. The field depends only on the house and the
target's position, so it is solved once for each distinct (house, target) of the split's
questions, in batches, and a `Loader(..., target_fields=True)` hands the rows out as
`Batch.target_distance`. The values are those the rollout solved itself (the same jitted
function; relaxing past convergence changes nothing): a test.

Memory: G * G * 4 bytes per distinct target (160 x 160 on the small preset: 100 KB; its train
split's 3,222 questions have 2,387 targets, 245 MB).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes.navigation import distance_field

CHUNK = 32  # targets solved per call (a fixed shape: one compiled program per grid size)


@dataclasses.dataclass(frozen=True)
class TargetFields:
    fields: np.ndarray  # (T, G, G) float32: one field per distinct (house, target position)
    row: np.ndarray  # (Q,) int32: each question's row of `fields` (-1: not a selected question)
    solve_s: float  # seconds it took to solve them

    def gather(self, idx) -> np.ndarray:
        """(B, G, G) the fields of questions `idx` (B,) of the split's pool."""
        rows = self.row[np.asarray(idx)]
        if np.any(rows < 0):
            bad = np.asarray(idx)[rows < 0][:5].tolist()
            raise ValueError(f"TargetFields.gather: questions {bad} are not selected questions of the split")
        return self.fields[rows]


@jax.jit
def _solve(free, origin, cell_size, target_xy):
    return jax.vmap(lambda f, o, c, t: distance_field(f, o, c, t).dist)(free, origin, cell_size, target_xy)


def solve_target_fields(split, progress: bool = False) -> TargetFields:
    """The distance fields of the distinct (house, target position) pairs of the split's selected
    questions (see the module docstring)."""
    q, sc = split.questions, split.scenes
    sel = np.flatnonzero(split.selected)
    house = np.asarray(q["house"], np.int64)
    xy = np.asarray(q["target_pose"], np.float32)[:, :2]
    keys = np.concatenate([house[sel, None].astype(np.float64), xy[sel].astype(np.float64)], 1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    row = np.full(len(house), -1, np.int32)
    row[sel] = np.asarray(inverse, np.int32).reshape(-1)
    first = np.zeros(len(uniq), np.int64)
    first[np.asarray(inverse).reshape(-1)[::-1]] = sel[::-1]  # a question of each distinct target
    grid = sc["free"].shape[1:]
    out = np.empty((len(uniq),) + grid, np.float32)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(uniq), desc=f"target fields ({split.name})", unit="target", leave=False)
    for s in range(0, len(uniq), CHUNK):
        qi = first[s:s + CHUNK]
        pad = np.resize(qi, CHUNK)  # a fixed shape; the repeats are dropped
        h = house[pad]
        d = _solve(jnp.asarray(sc["free"][h]), jnp.asarray(sc["grid_origin"][h]), jnp.asarray(sc["cell_size"][h]),
                   jnp.asarray(xy[pad]))
        out[s:s + len(qi)] = np.asarray(d)[:len(qi)]
        if bar is not None:
            bar.update(len(qi))
    if bar is not None:
        bar.close()
    return TargetFields(fields=out, row=row, solve_s=time.perf_counter() - t0)


def target_fields(split, progress: bool = False) -> TargetFields:
    """The split's TargetFields, solved on first use and kept on the split (`Split.target_fields`)
    for every later loader of this process (a Table 1 run's stages and evaluations share them)."""
    if split.target_fields is None:
        split.target_fields = solve_target_fields(split, progress=progress)
    return split.target_fields
