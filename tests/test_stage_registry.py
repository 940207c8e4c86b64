"""The stage registry: everything a stage's declaration implies is derived from it, and a new stage
is its own file plus one line (the registry's list of modules).

The worked example: a copy of the package with a toy stage added the way a contributor would
(`mindjax/train/toy.py` and its name in `registry.MODULES`), driven through the CLI in a child
python: `mindjax train toy` trains it, logs its terms, checkpoints, resumes and summarises it.
"""

import dataclasses
import difflib
import json
import os
import shutil
import subprocess

import pytest

import train_helpers as th
from mindjax.train import registry
from mindjax.train.agent import MODEL_NAMES, VARIANT_MODELS, AgentConfig
from mindjax.train.config import TrainConfig, load_config
from mindjax.train.stage import Stage, StageConfig


def test_train_config_has_one_section_per_registered_stage():
    fields = {f.name: f.type for f in dataclasses.fields(TrainConfig)}
    assert list(fields) == ["agent", *registry.STAGES]
    assert registry.STAGES == registry.MODULES
    for name, stage in registry.STAGE_DEFS.items():
        assert fields[name] is stage.config and issubclass(stage.config, StageConfig)
        assert isinstance(TrainConfig().stage(name), stage.config)
    cfg = load_config("mind", overrides={"bc.lr": 3e-3, "a2c": {"entropy_coef": 0.1}})
    assert cfg.bc.lr == 3e-3 and cfg.a2c.entropy_coef == 0.1
    with pytest.raises(ValueError, match="unknown stage 'ppo'"):
        cfg.stage("ppo")


def test_what_is_derived_from_the_declarations():
    # which stage's parameters stand for a model: the stages training it, a fine-tuning one first
    assert registry.PRODUCERS == {"perception": ("perception",), "vae": ("vae",), "imagery": ("imagery",),
                                  "qa": ("qa",), "navigator": ("a2c", "reinforce", "dagger", "bc"),
                                  "question": ("a2c", "reinforce", "dagger", "bc")}
    for m, producers in registry.PRODUCERS.items():
        assert all(m in registry.STAGE_DEFS[s].trains for s in producers)
    assert set(registry.PRODUCERS) == set(MODEL_NAMES)
    assert registry.NAV_STAGES == ("a2c", "reinforce", "dagger", "bc")
    assert registry.PRETRAIN_STAGES == ("perception", "vae", "imagery", "qa")
    assert registry.FINETUNE_STAGES == ("a2c", "reinforce", "dagger")
    # one property says which models a variant has; a stage reads those of them it needs
    for variant, models in VARIANT_MODELS.items():
        assert AgentConfig.create(variant, size="small").models == models
    assert registry.STAGE_DEFS["bc"].needed("pacman") == ("perception",)
    assert registry.STAGE_DEFS["bc"].needed("blindfold") == ()
    assert registry.STAGE_DEFS["a2c"].needed("mind") == ("perception", "vae", "imagery", "qa")


def test_the_cli_offers_the_registry_s_choices(capsys):
    from mindjax import cli

    for argv, choices in ((["train", "--help"], registry.STAGES), (["eval", "--help"], registry.NAV_STAGES)):
        with pytest.raises(SystemExit):
            cli.main(argv)
        assert "{" + ",".join(choices) + "}" in capsys.readouterr().out.replace("\n", "").replace(" ", "")


def test_a_stage_declaration_is_checked():
    s = registry.STAGE_DEFS["vae"]
    with pytest.raises(TypeError, match="config must be a StageConfig subclass"):
        dataclasses.replace(s, config=dict)
    with pytest.raises(TypeError, match="Data must be a NamedTuple"):
        dataclasses.replace(s, Data=dict)
    with pytest.raises(TypeError, match="validates: its Extra needs a field `val`"):
        dataclasses.replace(s, validate="recon")
    assert isinstance(s, Stage)


TOY = '''"""Stage `toy`: a worked example of a new stage (tests/test_stage_registry.py). It trains the
navigator's question encoder to bring its code towards `target` (a made-up objective), and keeps
its best parameters on val, checked every `val_every` updates: a field the loop reads, declared here."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.train.stage import Stage, StageConfig, Validation, masked_mean


@dataclasses.dataclass(frozen=True)
class ToyStageConfig(StageConfig):
    steps: int = 5
    batch_size: int = 4
    lr: float = 1e-2
    target: float = 0.5
    val_every: int = 2  # the loop reads it (StageConfig.val_every): no edit outside this file

    def __post_init__(self):
        super().__post_init__()
        checks.number(self, "target", allow_zero=True)


class Data(NamedTuple):
    tokens: jax.Array
    token_mask: jax.Array
    valid: jax.Array


class Extra(NamedTuple):
    seen: jax.Array  # questions trained on so far
    val: Validation  # the early-stopping record (Stage.validate)


def prepare(ctx, params, extra, batch, key):
    q = batch.questions
    return Data(tokens=q.tokens, token_mask=q.token_mask, valid=q.valid)


def loss(ctx, params, extra, data, key):
    code = ctx.agent.encode_question(params, data.tokens, data.token_mask)
    sq = masked_mean(jnp.mean((code - ctx.config.target) ** 2, -1), data.valid)
    return sq, {"toy_mse": sq}, {"code_mean": jnp.mean(code), "seen": extra.seen, "toy_score": -sq}


def after_update(ctx, extra, metrics, step):
    return extra._replace(seen=extra.seen + ctx.config.batch_size), {}


STAGE = Stage(name="toy", config=ToyStageConfig, trains=("question",), needs=(), prepare=prepare, loss=loss,
              Data=Data, Extra=Extra, init_extra=lambda ctx, params: Extra(seen=jnp.int32(0), val=Validation.start(params)),
              after_update=after_update, key_metric="toy_mse", frames=lambda ctx: 0, validate="toy_score")
'''


def _sources(root):
    out = {}
    for d, _, files in os.walk(os.path.join(root, "mindjax")):
        for f in files:
            if f.endswith(".py"):
                p = os.path.join(d, f)
                out[os.path.relpath(p, root)] = open(p).read().splitlines()
    return out


def test_a_new_stage_is_its_own_file_plus_one_line(tiny, tmp_path):
    src = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
    root = tmp_path / "checkout"
    shutil.copytree(os.path.join(src, "mindjax"), root / "mindjax", ignore=shutil.ignore_patterns("__pycache__"))
    (root / "mindjax" / "train" / "toy.py").write_text(TOY)
    reg = root / "mindjax" / "train" / "registry.py"
    text = reg.read_text()
    old = 'MODULES = ("perception", "vae", "imagery", "qa", "bc", "a2c", "reinforce", "dagger")'
    assert old in text
    reg.write_text(text.replace(old, old[:-1] + ', "toy")'))
    # what the contributor touched: the new file, and one line of one other file
    before, after = _sources(src), _sources(str(root))
    assert set(after) - set(before) == {os.path.join("mindjax", "train", "toy.py")}
    changed = [(f, line) for f in before for line in difflib.unified_diff(before[f], after[f], lineterm="", n=0)
               if line[:1] in "+-" and not line.startswith(("+++", "---"))]
    assert [f for f, _ in changed] == [os.path.join("mindjax", "train", "registry.py")] * 2, changed

    env = th.subprocess_env(PYTHONPATH=str(root))
    cfg = tmp_path / "toy.json"
    cfg.write_text(json.dumps({"toy.target": 0.25, "toy.log_every": 1, "toy.checkpoint_every": 2}))
    run = tmp_path / "run"

    def train(steps):
        cmd = [th.PYTHON, "-c", "import sys; from mindjax.cli import main; sys.exit(main())", "train", "toy",
               "--data", tiny, "--run", str(run), "--size", "small", "--config", str(cfg), "--steps", str(steps),
               "--quiet"]
        p = subprocess.run(cmd, env=env, cwd=str(root), capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        return json.loads(p.stdout.strip().splitlines()[-1])

    first = train(3)
    assert first["final_step"] == 3 and first["stage"] == "toy"
    again = train(6)  # resumes from its last checkpoint (update 3)
    summary = json.load(open(run / "summary.json"))
    assert summary["toy"]["final_step"] == 6 and summary["toy"]["resumed"] is True
    assert again["params_sha256"] == summary["toy"]["params_sha256"] != first["params_sha256"]
    recs = [json.loads(line) for line in open(run / "metrics.jsonl")]
    toy = [r for r in recs if r.get("stage") == "toy"]
    assert [r["step"] for r in toy] == list(range(1, 7))
    mse = [r["toy_mse"] for r in toy]
    assert mse[-1] < mse[0], mse  # it trains: the code moves towards its target
    assert [r["seen"] for r in toy] == [4 * i for i in range(6)]  # its Extra was carried and checkpointed
    # its own validation cadence, read by the loop: val checked every 2 updates and at each
    # command's last (3, then 6), the best kept
    assert [r["step"] for r in toy if "val_toy_score" in r] == [2, 3, 4, 6]
    assert summary["toy"]["val_best"] == pytest.approx(max(r["val_toy_score"] for r in toy if "val_toy_score" in r))
    resolved = json.load(open(run / "config-toy.json"))
    assert resolved["config"]["target"] == 0.25 and resolved["config"]["__type__"] == "ToyStageConfig"
