"""The geodesic distance field to each question's target, solved once per split and reused.

    fields = target_fields(ds["train"])      # TargetFields, kept on the split
    dist = fields.gather(question_index)     # (B, G, G) float32 NumPy: distance_field(...).dist,
                                             # each target's solved the first time it is asked for

Every episode of a rollout (a2c, reinforce, dagger, evaluation) starts from its target's distance
field (`mindjax.sim.env.Episode.distance`): the env reads r_p and d_T from it, the corrective
walker its labels. Solving it (`mindjax.scenes.navigation.distance_field`, a Bellman-Ford
relaxation over the house's grid, about as many sweeps as the farthest free cell is cells away)
takes ~6 ms a question on 2 CPU cores: about a fifth of a small MIND a2c update at batch 16
when every update solved its batch's fields again. The field depends only on the house and the
target's position, so it is solved once for each distinct (house, target) of the split's
questions, the first time a batch holds one of them (in chunks), and kept: a
`Loader(..., target_fields=True)` hands the rows out as `Batch.target_distance`. No field is
solved more often than the rollouts solved them before, and every later episode of that target
(another epoch, another stage or seed of one experiment, every evaluation) reads it. The values
are those the rollout solved itself (the same jitted function; relaxing past convergence changes
nothing): a test.

Memory: G * G * 4 bytes per distinct target solved (160 x 160 on the small preset: 100 KB; its
train split's 3,222 questions have 2,387 targets, 245 MB when all are solved).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes.navigation import distance_field

CHUNK = 32  # the most targets solved per call; a call solves a multiple of 8 (one program each)


class TargetFields:
    """The distance fields of a split's distinct (house, target position) pairs, each solved the
    first time a question of it is gathered (in chunks of CHUNK) and kept."""

    def __init__(self, split, progress: bool = False):
        q = split.questions
        sel = np.flatnonzero(split.selected)
        self.house = np.asarray(q["house"], np.int64)
        self.xy = np.asarray(q["target_pose"], np.float32)[:, :2]
        keys = np.concatenate([self.house[sel, None].astype(np.float64), self.xy[sel].astype(np.float64)], 1)
        uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = np.asarray(inverse).reshape(-1)
        self.row = np.full(len(self.house), -1, np.int32)  # (Q,) each question's target (-1: not selected)
        self.row[sel] = inverse
        self.first = np.zeros(len(uniq), np.int64)  # a question of each target
        self.first[inverse[::-1]] = sel[::-1]
        self.scenes = split.scenes
        # rows are written as they are solved (untouched pages of np.empty cost no memory)
        self.fields = np.empty((len(uniq),) + split.scenes["free"].shape[1:], np.float32)
        self.solved = np.zeros(len(uniq), bool)
        self.solve_s = 0.0  # seconds spent solving so far
        self.name, self.progress = split.name, progress

    def __len__(self) -> int:
        return len(self.fields)

    @property
    def nbytes(self) -> int:
        """Bytes of the fields solved so far."""
        return int(self.solved.sum()) * self.fields[0].nbytes

    def gather(self, idx) -> np.ndarray:
        """(B, G, G) the fields of questions `idx` (B,) of the split's pool, solving those not yet solved."""
        rows = self.row[np.asarray(idx)]
        if np.any(rows < 0):
            bad = np.asarray(idx)[rows < 0][:5].tolist()
            raise ValueError(f"TargetFields.gather: questions {bad} are not selected questions of the split")
        self.solve(rows)
        return self.fields[rows]

    def solve(self, rows=None) -> None:
        """Solve the fields of `rows` (default: every target of the split) not solved yet."""
        rows = np.arange(len(self)) if rows is None else np.asarray(rows)
        todo = np.unique(rows[~self.solved[rows]])
        if not len(todo):
            return
        t0 = time.perf_counter()
        bar = None
        if self.progress and len(todo) > CHUNK:
            from tqdm.auto import tqdm
            bar = tqdm(total=len(todo), desc=f"target fields ({self.name})", unit="target", leave=False)
        sc = self.scenes
        for s in range(0, len(todo), CHUNK):
            r = todo[s:s + CHUNK]
            qi = np.resize(self.first[r], -(-len(r) // 8) * 8)  # a multiple of 8; the repeats are dropped
            h = self.house[qi]
            d = _solve(jnp.asarray(sc["free"][h]), jnp.asarray(sc["grid_origin"][h]), jnp.asarray(sc["cell_size"][h]),
                       jnp.asarray(self.xy[qi]))
            self.fields[r] = np.asarray(d)[:len(r)]
            self.solved[r] = True
            if bar is not None:
                bar.update(len(r))
        if bar is not None:
            bar.close()
        self.solve_s += time.perf_counter() - t0


@jax.jit
def _solve(free, origin, cell_size, target_xy):
    return jax.vmap(lambda f, o, c, t: distance_field(f, o, c, t).dist)(free, origin, cell_size, target_xy)


def target_fields(split, progress: bool = False) -> TargetFields:
    """The split's TargetFields, kept on the split (`Split.target_fields`) for every later loader of
    this process (a Table 1 run's stages and evaluations share them); each field is solved the
    first time a batch asks for it."""
    if split.target_fields is None:
        split.target_fields = TargetFields(split, progress=progress)
    return split.target_fields
