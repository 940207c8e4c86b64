"""How well a run's world model sees and imagines, on held-out houses' expert paths.

    result = imagery_metrics(agent, params, dataset, split="test", ahead=5)
    mindjax eval --run RUN --split test --imagery      # RUN/eval/test-imagery[-N].{json,md}

Over `questions` selected questions of the split, evenly spaced over its houses (which are held
out: the splits share none), every pose of each expert path is rendered at the agent's camera and
encoded by the VAE (posterior mean m_t). Then, against baselines that know nothing:

- `vae_recon_mse`: per-pixel mean squared error (RGB in [0, 1]) of decode(m_t) against the frame;
- `mean_frame_mse`: the same for one constant image, the train split's mean frame (over the
  poses of `questions` of its questions, spread the same way): a VAE that draws the mean image scores this;
- `imagery_mse`: the MDN-RNN, stepped along the path from a zero carry on (m_t, a_t) as the
  imagery stage trains it, predicts the future code (with `ImageryConfig.stepping="action"`
  m_{t+k}, k = `ahead`; with "planner", stepped at the expert's planner steps only, the code at
  the next planner step, `mindjax.train.imagery`); the decoded mixture mean against the real
  frame there;
- `copy_mse`: decode(m_t), the present, against that same future frame ("nothing changes");
- `imagery_nll`: the mixture's negative log-likelihood of the true future code, per latent
  dimension (the imagery stage's loss); `copy_nll`: that of a unit-variance Gaussian centred on m_t;
- `active_units`: latent dimensions whose posterior mean varies over the frames (variance > 0.01),
  out of `latent_dim`.

Imagery figures average over the steps t whose future lies within the path: t + k <= n, or, with
planner stepping, the planner steps but the stop (`mean_ahead` is the mean number of actions
between a step and its future).
"""

from __future__ import annotations

import functools
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.storage import SCENE_FIELDS
from mindjax.models import imagery as mdn
from mindjax.scenes.arrays import SceneArrays
from mindjax.sim.camera import render

CHUNK = 256  # poses per jitted call
ACTIVE_VARIANCE = 0.01


@functools.lru_cache(maxsize=8)
def _encoder(agent, camera):
    def fn(params, scene, poses):
        rgb = jax.vmap(lambda s, p: render(s, p, camera))(scene, poses).rgb
        mu = agent.code(params, rgb)
        return rgb, mu, agent.mental_image(params, mu)

    return jax.jit(fn)


@functools.lru_cache(maxsize=8)
def _observe(agent):
    def fn(params, ms, acts, steps):
        im = agent.imagery
        held = steps if agent.config.imagery.stepping == "planner" else None
        return im.observe(params["imagery"], im.initial_carry(ms.shape[1:2]), ms, acts, held)[1]

    return jax.jit(fn)


@functools.lru_cache(maxsize=8)
def _decoder(agent):
    return jax.jit(agent.mental_image)


def _path_frames(agent, params, camera, split, qidx, progress_desc=None):
    """rgb (P, S, S, 3), codes (P, D), reconstructions (P, S, S, 3) of every pose of the questions
    qidx, and offsets (len(qidx) + 1,) of each question's poses in them."""
    q, sc = split.questions, split.scenes
    n = q["n_actions"][qidx].astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(n + 1)])
    qi = np.repeat(qidx, n + 1)
    ti = np.concatenate([np.arange(k + 1) for k in n]) if len(n) else np.zeros(0, np.int64)
    fn = _encoder(agent, camera)
    outs = []
    bar = None
    if progress_desc:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(qi), desc=progress_desc, unit="frame")
    for i in range(0, len(qi), CHUNK):
        sel = np.resize(np.arange(i, min(i + CHUNK, len(qi))), CHUNK)
        house = q["house"][qi[sel]]
        scene = SceneArrays(**{f: jnp.asarray(sc[f][house]) for f in SCENE_FIELDS})
        out = jax.device_get(fn(params, scene, jnp.asarray(q["expert_poses"][qi[sel], ti[sel]])))
        m = min(CHUNK, len(qi) - i)
        outs.append([np.asarray(x[:m]) for x in out])
        if bar is not None:
            bar.update(m)
    if bar is not None:
        bar.close()
    rgb, mu, recon = (np.concatenate([o[j] for o in outs]) for j in range(3))
    return rgb, mu, recon, offsets


def _questions(split, k):
    """`k` of the split's selected questions evenly spaced over it (0: all), as the navigation
    evaluation takes them (`mindjax.eval.evaluate.evaluated_questions`): the split is stored
    house by house, so its first k would come from a few houses."""
    from mindjax.eval.evaluate import evaluated_questions

    return evaluated_questions(np.flatnonzero(split.selected), k or None)


def trained_ahead(run: str) -> Optional[int]:
    """k, the actions ahead the run's imagery model predicts: the `imagery.ahead` of the imagery
    stage that trained it (in `run`, or in a run it took models from; the default if none says);
    None where the model steps at planner steps (`imagery.stepping="planner"`: it predicts the next
    planner step's code)."""
    import json
    import os

    from mindjax.train.imagery import ImageryStageConfig
    from mindjax.train.restore import run_roots
    from mindjax.train.runs import RunDir

    for root in run_roots([run]):
        path = os.path.join(root, "config-imagery.json")
        if "imagery" in RunDir(root, {}, True).read_summary() and os.path.isfile(path):
            with open(os.path.join(root, "config.json")) as f:  # the agent the stage trained
                if json.load(f)["agent"]["imagery"].get("stepping", "action") == "planner":
                    return None
            with open(path) as f:
                return int(json.load(f)["config"]["ahead"])
    return ImageryStageConfig().ahead


def future_steps(actions, n, stepping: str, ahead: Optional[int], max_repeats: int):
    """Where the imagery model steps and which step's code each step's prediction targets, along
    time-major expert paths actions (L, Q) of n (Q,) actions: (steps (L, Q) bool, t (S,), j (S,),
    target (S,)): the model moves on where `steps`; its prediction at step t of path j targets the
    code of step target (t + k, or the next planner step)."""
    from mindjax.models.navigator import expert_planner_steps
    from mindjax.train.imagery import next_steps

    L = actions.shape[0]
    on_path = np.arange(L)[:, None] < n[None, :]
    if stepping == "action":
        t, j = np.nonzero(np.arange(L)[:, None] + ahead <= n[None, :])
        return np.ones(actions.shape, bool), t, j, t + ahead
    steps = np.asarray(expert_planner_steps(jnp.asarray(actions), max_repeats)) & on_path
    nxt = np.asarray(next_steps(jnp.asarray(steps)))
    t, j = np.nonzero(steps & (nxt < L))
    return steps, t, j, nxt[t, j]


def imagery_metrics(agent, params, dataset, split: str = "test", ahead: Optional[int] = None, questions: int = 100,
                    progress: bool = False) -> dict:
    """The world model's figures (module docstring) over `questions` questions of `split` (0: all).
    `ahead`: k, for a model with `imagery.stepping="action"` (None: the imagery stage's default);
    a planner-stepped model predicts the next planner step and takes none."""
    from mindjax.train.imagery import ImageryStageConfig
    from mindjax.train.loop import camera_for

    if not agent.config.uses_mind:
        raise ValueError(f"--imagery: the run's variant {agent.config.variant!r} has no world model (only mind has)")
    stepping = agent.config.imagery.stepping
    if stepping == "planner" and ahead is not None:
        raise ValueError(f"ahead: the run's imagery model steps at planner steps (imagery.stepping='planner') and "
                         f"predicts the code at the next one; ahead applies to stepping='action' only (got {ahead!r})")
    if stepping == "action":
        ahead = ImageryStageConfig().ahead if ahead is None else ahead
        if isinstance(ahead, bool) or not isinstance(ahead, int) or ahead <= 0:
            raise ValueError(f"ahead: must be a positive integer (got {ahead!r})")
    camera = camera_for(agent.config)
    test = dataset[split]
    qidx = _questions(test, questions)
    train_rgb = _path_frames(agent, params, camera, dataset["train"], _questions(dataset["train"], questions))[0]
    mean_frame = train_rgb.mean(axis=0)
    del train_rgb
    rgb, mu, recon, off = _path_frames(agent, params, camera, test, qidx,
                                       progress_desc=f"world model on {split}" if progress else None)

    def mse(a, b):
        return float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))

    q = test.questions
    D = mu.shape[-1]
    n = q["n_actions"][qidx].astype(np.int64)
    L = int(n.max()) if len(n) else 1
    # every path at once, padded to the longest: codes (L, Q, D) and actions (L, Q), time-major
    pos = off[:-1, None] + np.minimum(np.arange(L)[None], n[:, None])  # (Q, L) rows of mu, clamped
    ms = np.swapaxes(mu[pos], 0, 1)
    acts = np.swapaxes(q["actions"][qidx, :L].astype(np.int32), 0, 1)
    steps, t, j, tt = future_steps(acts, n, stepping, ahead, agent.config.navigator.max_repeats)
    mix = _observe(agent)(params, jnp.asarray(ms), jnp.asarray(acts), jnp.asarray(steps))
    now, future = off[j] + t, off[j] + tt  # rows of the present and the target frame
    target = mu[future]
    picked = jax.tree.map(lambda x: x[t, j], mix)
    pred = np.asarray(mdn.mean(picked))
    im_nll = float(-np.sum(np.asarray(mdn.log_prob(picked, jnp.asarray(target)))))
    copy_nll = float(np.sum(0.5 * (target - mu[now]) ** 2 + 0.5 * math.log(2 * math.pi)))
    decode = _decoder(agent)
    im_se = copy_se = 0.0
    for i in range(0, len(t), CHUNK):
        sel = np.resize(np.arange(i, min(i + CHUNK, len(t))), CHUNK)
        m = min(CHUNK, len(t) - i)
        imagined = np.asarray(decode(params, jnp.asarray(pred[sel])))[:m].astype(np.float64)
        real = rgb[future[sel[:m]]].astype(np.float64)
        im_se += float(np.sum((imagined - real) ** 2))
        copy_se += float(np.sum((recon[now[sel[:m]]].astype(np.float64) - real) ** 2))
    n_steps = len(t)
    n_pix = n_steps * int(np.prod(rgb.shape[1:]))
    var = mu.var(axis=0)
    return {
        "split": split,
        "questions": int(len(qidx)),
        "question_ids": [int(i) for i in qidx],
        "frames": int(len(rgb)),
        "stepping": stepping,
        "ahead": ahead,
        "mean_ahead": float(np.mean(tt - t)) if n_steps else 0.0,
        "imagery_steps": n_steps,
        "latent_dim": int(D),
        "vae_recon_mse": mse(recon, rgb),
        "mean_frame_mse": mse(np.broadcast_to(mean_frame, rgb.shape), rgb),
        "imagery_mse": im_se / max(n_pix, 1),
        "copy_mse": copy_se / max(n_pix, 1),
        "imagery_nll": im_nll / max(n_steps * D, 1),
        "copy_nll": copy_nll / max(n_steps * D, 1),
        "active_units": int(np.sum(var > ACTIVE_VARIANCE)),
        "posterior_mean_variance": [float(v) for v in var],
    }


def future_words(r: dict) -> str:
    """What the prediction targets, in words: "5 actions ahead", or "at the next planner step (3.6
    actions ahead on average)"."""
    if r.get("stepping", "action") == "action":
        return f"{r['ahead']} actions ahead"
    return f"at the next planner step ({r['mean_ahead']:.1f} actions ahead on average)"


def imagery_markdown(r: dict) -> str:
    rows = [
        ("VAE reconstruction MSE", r["vae_recon_mse"], "mean train frame", r["mean_frame_mse"]),
        (f"imagined frame {future_words(r)}, MSE", r["imagery_mse"], "present frame (copy)", r["copy_mse"]),
        ("imagery NLL per latent dim", r["imagery_nll"], "unit Gaussian on the present code", r["copy_nll"]),
    ]
    out = ["| measure | model | baseline | baseline value | model / baseline |", "|---|---|---|---|---|"]
    for name, v, bname, b in rows:
        ratio = f"{v / b:.3f}" if b > 0 else "-"
        out.append(f"| {name} | {v:.5f} | {bname} | {b:.5f} | {ratio} |")
    out.append(f"\nactive latent units (posterior-mean variance > {ACTIVE_VARIANCE}): "
               f"{r['active_units']} / {r['latent_dim']}; {r['questions']} questions, {r['frames']} frames, "
               f"{r['imagery_steps']} imagery steps.")
    return "\n".join(out)


def write_imagery_eval(run: str, result: dict) -> tuple[str, str]:
    """RUN/eval/<split>-imagery[-N].json and .md (never overwriting)."""
    import json

    from mindjax.eval.evaluate import fresh_eval_paths

    jp, mp = fresh_eval_paths(run, f"{result['split']}-imagery")
    with open(jp, "w") as f:
        json.dump(result, f, indent=1, sort_keys=True)
    with open(mp, "w") as f:
        f.write(f"# World model of {result.get('run', '')} on {result['split']}\n\n" + imagery_markdown(result) + "\n")
    return jp, mp
