"""Trained agents that ship with mindjax: MIND and PACMAN with the answerer they share.

    import mindjax
    agent, params, info = mindjax.load_pretrained("mind-small")     # as mindjax.eval.load_agent gives
    info["figures"]                                                   # their held-out figures

    mindjax eval --pretrained mind-small --split test                 # on the tiny preset, shipped too
    mindjax viz episode --pretrained mind-small --question 0

Each agent is a manifest `weights/<name>.json` (the agent config, the command that trained it, the
dataset it trained on, its figures) and one Flax msgpack file per model, named by the hash of its
bytes, so that the models two agents share (perception, qa) are stored once. Loading checks the
config against the code's (a field the code lacks or has added is named), each file's hash, and
every parameter's shape against the code's model, naming the first that differs.

`export_pretrained(run, name)` writes an agent from a run folder (`experiments/export_pretrained.py`).
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Optional

WEIGHTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "weights")
# the tiny preset (seed 0) the shipped figures are measured on, as `mindjax data generate` writes it
SHIPPED_DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "tiny-s0")


def available() -> list[str]:
    """Names of the shipped agents."""
    if not os.path.isdir(WEIGHTS):
        return []
    return sorted(f[:-5] for f in os.listdir(WEIGHTS) if f.endswith(".json"))


def manifest(name: str, weights: str = WEIGHTS) -> dict:
    """The manifest of agent `name`; an unknown name is refused, listing the available ones."""
    path = os.path.join(weights, f"{name}.json")
    if not os.path.isfile(path):
        have = available() if weights == WEIGHTS else sorted(f[:-5] for f in os.listdir(weights) if f.endswith(".json"))
        raise ValueError(f"--pretrained: no agent named {name!r}; available: {', '.join(have) or 'none'}")
    with open(path) as f:
        return json.load(f)


def _check_config(name: str, saved: dict):
    from mindjax.train.agent import AgentConfig
    from mindjax.train.checkpoint import config_differences, config_from_dict, config_to_dict

    try:
        cfg = config_from_dict(AgentConfig, saved)
    except (TypeError, ValueError) as e:
        raise ValueError(f"pretrained {name!r}: its agent config does not build with this code ({e})") from None
    rebuilt = json.loads(json.dumps(config_to_dict(cfg), sort_keys=True))
    diff = config_differences(saved, rebuilt)
    if diff:
        raise ValueError(f"pretrained {name!r}: its agent config does not match this code's at "
                         f"{', '.join('agent.' + d for d in diff)} (weights of another mindjax version)")
    return cfg


def _check_shapes(name: str, model: str, got, template):
    import jax

    want = dict(jax.tree_util.tree_flatten_with_path(template)[0])
    have = dict(jax.tree_util.tree_flatten_with_path(got)[0])
    for path in sorted(set(want) | set(have), key=jax.tree_util.keystr):
        w, h = want.get(path), have.get(path)
        if w is None or h is None or tuple(w.shape) != tuple(h.shape) or w.dtype != h.dtype:
            where = f"{model}{jax.tree_util.keystr(path)}"
            raise ValueError(f"pretrained {name!r}: parameter {where} is "
                             f"{'absent' if h is None else f'{h.dtype}{tuple(h.shape)}'} in the weights but "
                             f"{'absent' if w is None else f'{w.dtype}{tuple(w.shape)}'} in this code's model")


def load_pretrained(name: str, weights: str = WEIGHTS, zero_imagination: bool = False):
    """(agent, params, info) of shipped agent `name`, as `mindjax.eval.load_agent` gives a run's
    (`zero_imagination`: a MIND agent whose planner reads zeros for its imagination):
    info has "nav_stage", "variant", "untrained" (empty), "data" (None: pass a dataset), and
    "pretrained", "ahead" (the imagery's trained actions ahead), "trained_by", "figures"."""
    import flax.serialization
    import jax
    import numpy as np

    from mindjax.train.agent import Agent

    m = manifest(name, weights)
    cfg = _check_config(name, m["agent"])
    if zero_imagination and not cfg.uses_mind:
        raise ValueError(f"--zero-imagination needs a MIND agent ({name!r} is {cfg.variant})")
    agent = Agent(cfg, zero_imagination=zero_imagination)
    template = jax.eval_shape(lambda: agent.init(jax.random.key(0), tuple(m["models"])))
    params = {}
    for model, file in m["models"].items():
        path = os.path.join(weights, file)
        if not os.path.isfile(path):
            raise ValueError(f"pretrained {name!r}: its {model!r} weights file {path!r} is missing")
        with open(path, "rb") as f:
            blob = f.read()
        if hashlib.sha256(blob).hexdigest()[:16] != file.rsplit("-", 1)[-1].split(".")[0]:
            raise ValueError(f"pretrained {name!r}: {path!r} is damaged (its bytes do not hash to its name)")
        state = flax.serialization.msgpack_restore(blob)
        got = flax.serialization.from_state_dict(template[model], state)
        _check_shapes(name, model, got, template[model])
        params[model] = jax.tree.map(lambda x: np.asarray(x), got)
    if set(params) != set(agent.config.models):
        raise ValueError(f"pretrained {name!r}: holds {sorted(params)}, the {cfg.variant} agent uses "
                         f"{list(agent.config.models)}")
    info = {"nav_stage": m["nav_stage"], "variant": cfg.variant, "untrained": [], "data": None, "pretrained": name,
            "ahead": m.get("ahead"), "trained_by": m.get("trained_by"), "figures": m.get("figures", {})}
    return agent, params, info


def export_pretrained(run: str, name: str, weights: str = WEIGHTS, nav_stage: Optional[str] = None,
                      trained_by: Optional[str] = None, overwrite: bool = False) -> dict:
    """Write run folder `run`'s agent (its navigator from `nav_stage`, default load_agent's) as
    shipped agent `name`: the manifest and one msgpack file per model. Refuses an existing name
    unless `overwrite`. Returns the manifest (without figures: `add_figures` adds them)."""
    import flax.serialization
    import jax

    from mindjax.eval.evaluate import load_agent
    from mindjax.eval.imagery import trained_ahead
    from mindjax.train.checkpoint import config_to_dict

    path = os.path.join(weights, f"{name}.json")
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace agent {name!r}")
    agent, params, info = load_agent(run, nav_stage)
    if info["untrained"]:
        raise ValueError(f"{run!r}: {info['untrained']} are untrained; nothing to ship")
    os.makedirs(weights, exist_ok=True)
    files = {}
    for model in agent.config.models:
        blob = flax.serialization.msgpack_serialize(jax.tree.map(lambda x: jax.device_get(x),
                                                                 flax.serialization.to_state_dict(params[model])))
        file = f"{model}-{hashlib.sha256(blob).hexdigest()[:16]}.msgpack"
        if not os.path.exists(os.path.join(weights, file)):
            with open(os.path.join(weights, file), "wb") as f:
                f.write(blob)
        files[model] = file
    with open(os.path.join(run, "summary.json")) as f:
        summary = json.load(f)
    with open(os.path.join(run, "config.json")) as f:
        dataset = json.load(f)["dataset"]
    m = {"name": name, "variant": info["variant"], "nav_stage": info["nav_stage"],
         "agent": json.loads(json.dumps(config_to_dict(agent.config), sort_keys=True)), "models": files,
         "ahead": trained_ahead(run) if agent.config.uses_mind else None, "trained_by": trained_by,
         "trained_on": dataset,
         "params_sha256": {s: summary[s]["params_sha256"] for s in summary if "params_sha256" in summary[s]}}
    with open(path, "w") as f:
        json.dump(m, f, indent=1, sort_keys=True)
    return m


# the figures a manifest quotes, per level and over all
FIGURE_METRICS = ("d_0", "d_T", "d_min", "success", "spl", "stop", "episode_length", "accuracy", "n")
# the per-episode record kept as the reference a fresh evaluation is checked against
REFERENCE_FIELDS = ("question", "level", "valid", "d_T", "success", "accuracy", "episode_length")


def figures_of(result: dict) -> dict:
    """The manifest's summary of a `mindjax.eval.evaluate` result: FIGURE_METRICS per level and
    over all, and "chance", the question-weighted chance accuracy of the episodes evaluated."""
    out = {lvl: {k: row.get(k) for k in FIGURE_METRICS} for lvl, row in result["aggregate"].items()}
    by = result["by_type"]["all"].values()
    n = sum(r["n"] for r in by)
    out["chance"] = sum(r["n"] * r["chance"] for r in by) / n if n else None
    return out


def reference_of(result: dict) -> dict:
    """The per-episode reference of a `mindjax.eval.evaluate` result: {field: [one per episode]}
    for REFERENCE_FIELDS, in the result's (level-major) order."""
    return {k: [e[k] for e in result["episodes"]] for k in REFERENCE_FIELDS}


def add_figures(name: str, data: str, split: str = "test", heldout: Optional[dict] = None,
                weights: str = WEIGHTS, progress: bool = True) -> dict:
    """Evaluate shipped agent `name` on `data`'s `split` (every question, the default protocol of
    `mindjax eval`), with the random walker behind the same answerer, and write the figures into
    its manifest: {"data", "agent", "random_walker"} (figures_of), the agent's per-episode reference
    (REFERENCE_FIELDS) and `heldout`, figures quoted from the training dataset's own held-out split."""
    from mindjax.data import load_dataset
    from mindjax.eval.evaluate import evaluate

    agent, params, info = load_pretrained(name, weights)
    ds = load_dataset(data)
    res = evaluate(agent, params, ds, split=split, progress=progress)
    rnd = evaluate(agent, params, ds, split=split, driver="random", progress=progress)
    m = manifest(name, weights)
    m["figures"] = {"data": {"preset": ds.config.preset, "seed": int(ds.manifest["seed"]), "split": split,
                             "questions": len({e["question"] for e in res["episodes"]}), "max_actions": res["max_actions"],
                             "spawn_heading": res["spawn_heading"]},
                    "agent": figures_of(res), "random_walker": figures_of(rnd), "heldout": heldout or {}}
    m["reference"] = reference_of(res)
    with open(os.path.join(weights, f"{name}.json"), "w") as f:
        json.dump(m, f, indent=1, sort_keys=True)
    return m


def figures_markdown(names=None, weights: str = WEIGHTS) -> str:
    """A Markdown table of the shipped agents' figures (`mindjax pretrained`): on the tiny preset's
    test split beside the random walker, and quoted from their training dataset's held-out split."""
    rows = ["| agent | navigator | data | questions | d_T T-10 / T-30 / T-50 (m) | success T-10 / T-30 / T-50 | "
            "QA accuracy (all) | random walker: d_T / QA (all) | chance |", "|" + "---|" * 9]

    def levels(f, k):
        return " / ".join("-" if f.get(lvl, {}).get(k) is None else f"{f[lvl][k]:.2f}" for lvl in ("T-10", "T-30", "T-50"))

    for name in names or available():
        m = manifest(name, weights)
        fig = m.get("figures") or {}
        if not fig:
            rows.append(f"| {name} | {m['variant']} ({m['nav_stage']}) | (no figures) |" + " |" * 6)
            continue
        a, r, d = fig["agent"], fig["random_walker"], fig["data"]
        rows.append(f"| {name} | {m['variant']} ({m['nav_stage']}) | {d['preset']} s{d['seed']} {d['split']} | "
                    f"{d['questions']} | {levels(a, 'd_T')} | {levels(a, 'success')} | {a['all']['accuracy']:.2f} | "
                    f"{r['all']['d_T']:.2f} / {r['all']['accuracy']:.2f} | {a['chance']:.2f} |")
        h = fig.get("heldout") or {}
        if h:
            f = h["figures"]
            rows.append(f"| {name} | {m['variant']} ({m['nav_stage']}) | {m['trained_on']['preset']} test (its own "
                        f"dataset's held-out split) | {h['questions']} | {levels(f, 'd_T')} | {levels(f, 'success')} | "
                        f"{f['all']['accuracy']:.2f} | | |")
    return "\n".join(rows)


def tiny_dataset(root: Optional[str] = None, progress: bool = True) -> str:
    """The held-out dataset the shipped agents are evaluated on without --data: the tiny preset
    (seed 0). None of its houses is one the shipped agents trained on (house seeds differ). It
    ships beside the weights (SHIPPED_DATA, 4 MB, the files `mindjax data generate --preset tiny`
    writes, which tests/test_pretrained.py checks), so that no command waits for its generation;
    when that copy does not load with this code (another dataset format), it is generated once
    into `root` (default $MINDJAX_DATA, else ~/.cache/mindjax/data) as tiny-s0/."""
    from mindjax.data import DatasetError, load_dataset, preset
    from mindjax.data.generate import generate

    def is_tiny_s0(path: str) -> bool:
        try:
            ds = load_dataset(path)
        except (DatasetError, OSError, ValueError):
            return False
        return ds.config == preset("tiny") and int(ds.manifest.get("seed", -1)) == 0

    if root is None and is_tiny_s0(SHIPPED_DATA):
        return SHIPPED_DATA
    root = root or os.environ.get("MINDJAX_DATA", os.path.join(os.path.expanduser("~"), ".cache", "mindjax", "data"))
    out = os.path.join(root, "tiny-s0")
    if os.path.isfile(os.path.join(out, "manifest.json")):  # made before: verified, and checked to be that preset
        if not is_tiny_s0(out):
            raise ValueError(f"{out!r} is not the tiny preset of seed 0; move it away or pass --data DIR")
        return out
    generate(out, preset("tiny"), seed=0, workers=min(2, os.cpu_count() or 1), progress=progress)  # resumes a partial one
    return out


__all__ = ["WEIGHTS", "SHIPPED_DATA", "available", "manifest", "load_pretrained", "export_pretrained", "add_figures", "figures_of",
           "figures_markdown", "reference_of", "tiny_dataset"]
