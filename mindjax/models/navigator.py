"""The PACMAN navigator (EmbodiedQA), optionally planning in MIND (paper, Sec. 4).

The image input is the frozen perception CNN's flattened feature map; the navigator's own
trainable layer `image_proj` (Dense + ReLU, `image_embed_dim`) reads it (EmbodiedQA: each model
owns the fc layer over the frozen CNN's map), and both heads below take that embedding.

Planner: a recurrent cell (`rnn="lstm"`, the paper; `"gru"`, the EmbodiedQA
code) over [image embedding, question encoding, embedding of the previous planner
action, and — when `use_mind` — the imagery model's hidden state h_t], through
a ReLU input layer. Heads: logits over the 4 actions {0 forward, 1 turn left,
2 turn right, 3 stop} and a value estimate for the critic.

Controller: an MLP over [planner hidden state, image embedding, embedding of the
planner's action] giving two logits, {0 return control, 1 continue (carry the
action out once more)}.

Hierarchical bookkeeping (`policy_step`, one primitive action per call, so a
rollout is a single `lax.scan`): at a *planner step* the planner picks an action
and it is carried out once; at each later step the controller decides whether to
carry it out again (continue) or give control back, in which case the planner
picks a new action from the current frame in the same call. One planner action
is carried out at most `max_repeats` (5) times in a row: after the 5th, control
returns to the planner whatever the controller says. The first call of an
episode, and any call after a stop, is a planner step. One forward is 0.25 m and
one turn 9 degrees (mindjax.sim.physics).

Auxiliary heads (`aux_heads`, none by default): one linear read-out each of the planner's hidden
state, trained by behaviour cloning on targets of the expert path (mindjax.train.aux_objectives)
so that the state itself comes to carry them; no action is computed from them, and their
parameters exist only when the option names them (a default navigator's tree is unchanged).

PACMAN is `NavigatorConfig(use_mind=False)` (see mindjax.models.baselines).

Outside jit, `planner_step`, `controller_step` and `policy_step` raise
ValueError when an input holds NaN or inf; under jit they do no check.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.actions import NUM_ACTIONS, STOP
from mindjax.models import _common as C

# the auxiliary heads a navigator may have (NavigatorConfig.aux_heads), in this order:
#   progress   regression: actions left to the path's arrival at the target's position, scaled
#   stop_near  a logit: the expert stops within the next few actions
AUX_HEADS = ("progress", "stop_near")

@dataclasses.dataclass(frozen=True)
class NavigatorConfig:
    image_dim: int = 2048  # PerceptionConfig.feature_dim (the flattened feature map)
    image_embed_dim: int = 128  # the navigator's own projection of that map
    question_dim: int = 128  # QuestionConfig.hidden
    mind_dim: int = 512  # ImageryConfig.hidden
    use_mind: bool = True  # False: the PACMAN baseline
    rnn: str = "lstm"  # "lstm" (paper) | "gru" (EmbodiedQA code)
    hidden: int = 256  # planner state size
    input_dim: int = 256  # planner input layer width
    action_embed_dim: int = 32
    controller_hidden: int = 256
    num_actions: int = NUM_ACTIONS
    max_repeats: int = 5  # a planner action is carried out at most this many times in a row
    aux_heads: tuple[str, ...] = ()  # auxiliary read-outs of the planner state (AUX_HEADS), trained by bc

    def __post_init__(self):
        checks.positive_int(self, "image_dim", "image_embed_dim", "question_dim", "mind_dim", "hidden", "input_dim", "action_embed_dim",
                       "controller_hidden", "num_actions", "max_repeats")
        if not isinstance(self.use_mind, bool):
            checks.bad(self, "use_mind", "must be a bool")
        checks.one_of(self, "rnn", ("lstm", "gru"))
        if self.num_actions != NUM_ACTIONS:
            checks.bad(self, "num_actions", f"must be {NUM_ACTIONS} (forward, turn left, turn right, stop)")
        heads = self.aux_heads
        # one order, so that one set of heads is one config (and one checkpoint's config)
        if not (isinstance(heads, tuple) and all(h in AUX_HEADS for h in heads)
                and list(heads) == [h for h in AUX_HEADS if h in heads]):
            checks.bad(self, "aux_heads", f"must be a tuple of distinct names from {list(AUX_HEADS)}, in that order")

    @property
    def start_action(self) -> int:
        """Id of the 'no previous action' embedding fed at an episode's first planner step."""
        return self.num_actions


class _NavigatorModule(nn.Module):
    config: NavigatorConfig

    def setup(self):
        c = self.config
        self.action_embed = nn.Embed(c.num_actions + 1, c.action_embed_dim, name="action_embed")
        self.image_proj = nn.Dense(c.image_embed_dim, name="image_proj")
        self.planner_in = nn.Dense(c.input_dim, name="planner_in")
        self.cell = (nn.OptimizedLSTMCell(c.hidden, name="planner_lstm") if c.rnn == "lstm"
                     else nn.GRUCell(c.hidden, name="planner_gru"))
        self.policy = nn.Dense(c.num_actions, name="policy")
        self.value = nn.Dense(1, name="value")
        self.ctrl_hidden = nn.Dense(c.controller_hidden, name="controller_hidden")
        self.ctrl_out = nn.Dense(2, name="controller_out")
        # linear, so that what a head reads out the planner state itself must hold
        self.aux_out = {n: nn.Dense(1, name=f"aux_{n}") for n in c.aux_heads}

    def planner(self, carry, image, question, prev_action, mind):
        parts = [nn.relu(self.image_proj(image)), question, self.action_embed(prev_action)]
        if self.config.use_mind:
            parts.append(mind)
        x = nn.relu(self.planner_in(jnp.concatenate(parts, axis=-1)))
        carry, h = self.cell(carry, x)
        return carry, self.policy(h), self.value(h)[..., 0]

    def controller(self, h, image, action):
        x = jnp.concatenate([h, nn.relu(self.image_proj(image)), self.action_embed(action)], axis=-1)
        return self.ctrl_out(nn.relu(self.ctrl_hidden(x)))

    def aux(self, h):
        return {n: head(h)[..., 0] for n, head in self.aux_out.items()}

    def __call__(self, carry, image, question, prev_action, mind):
        # (init only) every layer once, the auxiliary heads too, so that their parameters exist
        carry, logits, value = self.planner(carry, image, question, prev_action, mind)
        h = carry[1] if self.config.rnn == "lstm" else carry
        return self.controller(h, image, jnp.argmax(logits, -1)), value, self.aux(h)


@flax.struct.dataclass
class PolicyCarry:
    planner: object  # the planner cell's carry: (c, h) for lstm, h for gru
    action: jax.Array  # int32 (...,): the planner action being carried out
    repeats: jax.Array  # int32 (...,): times it has been carried out since the planner chose it
    started: jax.Array  # bool (...,): False before an episode's first step


@flax.struct.dataclass
class PolicyOutput:
    action: jax.Array  # int32 (...,): the primitive action to carry out now
    planned: jax.Array  # bool: the planner chose it in this call
    forced: jax.Array  # bool: control returned without asking the controller (first step, stop, max_repeats)
    planner_logits: jax.Array  # (..., 4), the planner's logits (computed every call, used when planned)
    value: jax.Array  # (...,): the critic's value of the planner state this call's planner update gives (use where planned)
    planner_log_prob: jax.Array  # (...,): log pi(action) when planned, else 0
    controller_logits: jax.Array  # (..., 2): {return, continue}
    controller_continue: jax.Array  # bool: the controller's (unforced) decision
    controller_log_prob: jax.Array  # (...,): log p(decision) when the controller was asked, else 0


def must_plan(carry: PolicyCarry, max_repeats: int) -> jax.Array:
    """Where control returns to the planner without asking the controller: an episode's first
    step, after a stop, or once the action has been carried out `max_repeats` times."""
    return (~carry.started) | (carry.action == STOP) | (carry.repeats >= max_repeats)


def teacher_plan(carry: PolicyCarry, action, forced, planned=None) -> jax.Array:
    """Where a teacher-forced step's planner chose `action` (...,): where it must (`forced`), and
    else where `planned` says (a recorded rollout's), or, without it, the expert's rule: where the
    action changes (the controller continues where it repeats)."""
    return forced | ((action != carry.action) if planned is None else jnp.asarray(planned, bool))


def _advance(carry: PolicyCarry, plan, action, planner) -> PolicyCarry:
    """The bookkeeping after one primitive step that carried out `action` (planner chose it where `plan`)."""
    return PolicyCarry(planner=planner, action=action,
                       repeats=jnp.where(plan, 1, carry.repeats + 1).astype(jnp.int32),
                       started=jnp.ones_like(carry.started))


def expert_planner_steps(actions, max_repeats: int) -> jax.Array:
    """(T, ...) bool: the planner steps of an action sequence (T, ...) carried out from an episode's
    start by `policy_step`'s teacher-forced rule (`teacher_plan` without `planned`): the first step,
    every change of action, and every `max_repeats`-th repeat. No parameters are needed."""
    actions = jnp.asarray(actions, jnp.int32)
    b = actions.shape[1:]
    carry0 = PolicyCarry(planner=(), action=jnp.full(b, STOP, jnp.int32), repeats=jnp.zeros(b, jnp.int32),
                         started=jnp.zeros(b, bool))

    def body(carry, a):
        plan = teacher_plan(carry, a, must_plan(carry, max_repeats))
        return _advance(carry, plan, a, ()), plan

    return jax.lax.scan(body, carry0, actions)[1]


@dataclasses.dataclass(frozen=True)
class Navigator(C.PureModel):
    """Planner + controller as pure functions over an explicit parameter pytree."""

    config: NavigatorConfig = NavigatorConfig()

    @property
    def module(self) -> _NavigatorModule:
        return _NavigatorModule(self.config)

    def initial_planner_carry(self, batch_shape: tuple[int, ...] = ()):
        z = jnp.zeros(tuple(batch_shape) + (self.config.hidden,), jnp.float32)
        return (z, z) if self.config.rnn == "lstm" else z

    def initial_carry(self, batch_shape: tuple[int, ...] = ()) -> PolicyCarry:
        b = tuple(batch_shape)
        return PolicyCarry(planner=self.initial_planner_carry(b), action=jnp.full(b, STOP, jnp.int32),
                           repeats=jnp.zeros(b, jnp.int32), started=jnp.zeros(b, bool))

    def planner_hidden(self, planner_carry):
        return planner_carry[1] if self.config.rnn == "lstm" else planner_carry

    def _init_params(self, key):
        c = self.config
        return self.module.init(key, self.initial_planner_carry((1,)), jnp.zeros((1, c.image_dim)),
                                jnp.zeros((1, c.question_dim)), jnp.zeros((1,), jnp.int32),
                                jnp.zeros((1, c.mind_dim)))["params"]

    def _check(self, where, image, question, mind):
        c = self.config
        C.check_last_dim(where, "image", image, c.image_dim, "NavigatorConfig.image_dim")
        if question is not None:
            C.check_last_dim(where, "question", question, c.question_dim, "NavigatorConfig.question_dim")
        if c.use_mind:
            if mind is None:
                raise ValueError(f"{where}: NavigatorConfig.use_mind=True needs the imagery model's hidden state `mind`")
            C.check_last_dim(where, "mind", mind, c.mind_dim, "NavigatorConfig.mind_dim")
        C.check_finite(where, image=image, question=question, mind=mind if c.use_mind else None)

    def planner_step(self, params, carry, image, question, prev_action, mind=None):
        """(carry, logits (..., 4), value (...,)) from the image feature (..., image_dim), the question
        encoding (..., question_dim), the previous planner action ids (...,) (`config.start_action` at
        an episode's start) and, in MIND mode, the imagery hidden state (..., mind_dim)."""
        self._check("Navigator.planner_step", image, question, mind)
        c = self.config
        if not c.use_mind:
            mind = None
        return self.module.apply({"params": params}, carry, jnp.asarray(image, jnp.float32),
                                 jnp.asarray(question, jnp.float32), jnp.asarray(prev_action, jnp.int32),
                                 None if mind is None else jnp.asarray(mind, jnp.float32),
                                 method=_NavigatorModule.planner)

    def controller_step(self, params, planner_h, image, action):
        """Controller logits (..., 2) over {0 return control, 1 continue}."""
        where = "Navigator.controller_step"
        C.check_last_dim(where, "planner_h", planner_h, self.config.hidden, "NavigatorConfig.hidden")
        C.check_last_dim(where, "image", image, self.config.image_dim, "NavigatorConfig.image_dim")
        C.check_finite(where, planner_h=planner_h, image=image)
        return self.module.apply({"params": params}, jnp.asarray(planner_h, jnp.float32), jnp.asarray(image, jnp.float32),
                                 jnp.asarray(action, jnp.int32), method=_NavigatorModule.controller)

    def aux_predictions(self, params, planner_h) -> dict:
        """{head: (...,)} of `config.aux_heads` from planner hidden states (..., hidden): a
        regression value for "progress", a logit for "stop_near"; {} without heads."""
        C.check_last_dim("Navigator.aux_predictions", "planner_h", planner_h, self.config.hidden, "NavigatorConfig.hidden")
        if not self.config.aux_heads:
            return {}
        return self.module.apply({"params": params}, jnp.asarray(planner_h, jnp.float32), method=_NavigatorModule.aux)

    def policy_step(self, params, key, carry: PolicyCarry, image, question, mind=None, greedy: bool = False,
                    action=None, planned=None):
        """One primitive action: (carry, PolicyOutput). Samples from the planner and controller with
        `key` (typed), or takes their argmax when `greedy` (static). See the module docstring.

        Teacher-forced, the same step takes a given `action` (...,) int instead (key may be None):
        `planned` (..., bool) says where the planner chose it (a recorded rollout's
        `PolicyOutput.planned`); without it, the expert's rule (`teacher_plan`) decides: the
        planner chooses where it must or where the action changes, the controller continues where
        the action repeats (`expert_planner_steps` gives those steps without the networks). The
        outputs (logits, values, log-probs of the decisions taken) are then those of the given
        decisions: one rule serves rollouts, behaviour cloning and the actor-critic losses
        (`mindjax.train.agent.Agent.replay`)."""
        self._check("Navigator.policy_step", image, question, mind)
        c = self.config
        forced = must_plan(carry, c.max_repeats)
        ctrl_logits = self.controller_step(params, self.planner_hidden(carry.planner), image, carry.action)
        prev = jnp.where(carry.started, carry.action, c.start_action)
        new_planner, logits, value = self.planner_step(params, carry.planner, image, question, prev, mind)
        if action is None:
            C.require_key(key, "Navigator.policy_step")
            k_ctrl, k_plan = jax.random.split(key)
            cont = (jnp.argmax(ctrl_logits, -1) if greedy else jax.random.categorical(k_ctrl, ctrl_logits)) == 1
            plan = ~(cont & ~forced)
            chosen = jnp.argmax(logits, -1) if greedy else jax.random.categorical(k_plan, logits)
        else:
            chosen = jnp.asarray(action, jnp.int32)
            plan = teacher_plan(carry, chosen, forced, planned)
            cont = ~plan
        action = jnp.where(plan, chosen, carry.action).astype(jnp.int32)

        logp = jax.nn.log_softmax(logits, -1)
        ctrl_logp = jax.nn.log_softmax(ctrl_logits, -1)
        planner_lp = jnp.where(plan, jnp.take_along_axis(logp, action[..., None], -1)[..., 0], 0.0)
        ctrl_lp = jnp.where(forced, 0.0, jnp.take_along_axis(ctrl_logp, cont.astype(jnp.int32)[..., None], -1)[..., 0])

        new_carry = _advance(carry, plan, action, C.where_tree(plan, new_planner, carry.planner))
        out = PolicyOutput(action=action, planned=plan, forced=forced, planner_logits=logits, value=value,
                           planner_log_prob=planner_lp, controller_logits=ctrl_logits, controller_continue=cont,
                           controller_log_prob=ctrl_lp)
        return new_carry, out
