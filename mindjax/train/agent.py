"""The whole agent: the models wired together, as pure functions over one parameter dict.

    cfg = AgentConfig.create("mind")                 # "pacman" | "mind" | "blindfold"
    agent = Agent(cfg)
    params = agent.init(key)                         # {"perception", "vae", "imagery", "question", "navigator", "qa"}
    carry = agent.initial_carry((B,))
    carry, out = agent.act(params, key, carry, agent.view(frame), q_enc)   # one primitive action per env step
    logits = agent.answer(params, carry, tokens, token_mask)

Variants share this one code path:
  pacman     the navigator without the MIND input (EmbodiedQA's PACMAN)
  mind       the planner reads the imagery model's hidden state h_t; mental images and r_m available
  blindfold  question only: the navigator and the answerer see no frames (image features are zero)

What the agent sees of a camera frame is `Agent.view(frame)`: its RGB image, plus depth as a 4th
channel when `perception.depth_input` is set (`mindjax.models.perception.observation`). Perception
reads the whole view; the VAE reads its RGB channels only (MIND's mental images are RGB).

At each primitive step the agent encodes the view (perception features, and in MIND mode the
VAE code m_t of its RGB), takes a policy step (planner/controller), then steps the imagery model with
(m_t, a_t): its mixture over the future code is the imagined consequence of the chosen action,
whose mean, decoded by the VAE, is the mental image M_t. The planner at step t reads h_t, the
imagery state before (m_t, a_t). With `imagery.stepping="planner"` (the paper's) the imagery state
moves on at the planner's steps only, so the future is the next planner step's code and the
controller's repeats leave h as it was; with "action" it moves on at every step and the future is
the code k actions on (mindjax.models.imagery). The last `QAConfig.num_frames` frame features are
kept in a buffer for the answerer (only frames the agent itself saw).

`Agent(cfg, zero_imagination=True)` is MIND with its imagination taken away at evaluation: the
planner reads zeros where it reads h_t, everything else (the imagery model's steps, the mental
images) as before. It is the control that tells whether a trained MIND navigator uses what it
imagines (`mindjax eval --zero-imagination`).

`replay` recomputes the navigator's outputs along a recorded (or expert) action sequence with
gradients, by the same teacher-forced step that `act` takes when an `action` drives it:
behaviour cloning and the actor-critic losses both use it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import flax.struct
import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.models import (
    VAE, ImageryConfig, ImageryModel, Navigator, NavigatorConfig, PerceptionCNN, PerceptionConfig, QAConfig,
    QAModel, QuestionConfig, QuestionEncoder, VAEConfig, with_mental_image,
)
from mindjax.models import imagery as imagery_lib
from mindjax.models import perception as perception_lib
from mindjax.models._common import where_tree
from mindjax.models.navigator import PolicyCarry, PolicyOutput, expert_planner_steps

VARIANTS = ("pacman", "mind", "blindfold")
SIZES = ("paper", "small")  # AgentConfig.create's model sizes
MODEL_NAMES = ("perception", "vae", "imagery", "question", "navigator", "qa")
_MODEL_TYPES = {"perception": PerceptionCNN, "vae": VAE, "imagery": ImageryModel, "question": QuestionEncoder,
                "navigator": Navigator, "qa": QAModel}
# the models each variant has: PACMAN has no MIND module (vae, imagery), the blindfold no eyes
VARIANT_MODELS = {"mind": MODEL_NAMES, "pacman": ("perception", "question", "navigator", "qa"),
                  "blindfold": ("question", "navigator", "qa")}


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    variant: str = "mind"
    perception: PerceptionConfig = PerceptionConfig()
    vae: VAEConfig = VAEConfig()
    imagery: ImageryConfig = ImageryConfig()
    question: QuestionConfig = QuestionConfig()  # the navigator's question encoder
    navigator: NavigatorConfig = NavigatorConfig()
    qa: QAConfig = QAConfig()

    def __post_init__(self):
        checks.one_of(self, "variant", VARIANTS)
        p, v, im, q, n, a = self.perception, self.vae, self.imagery, self.question, self.navigator, self.qa
        links = [
            ("vae.image_size", v.image_size, p.image_size, "perception.image_size"),
            ("imagery.latent_dim", im.latent_dim, v.latent_dim, "vae.latent_dim"),
            ("navigator.image_dim", n.image_dim, p.feature_dim, "perception.feature_dim"),
            ("navigator.question_dim", n.question_dim, q.hidden, "question.hidden"),
            ("navigator.mind_dim", n.mind_dim, im.hidden, "imagery.hidden"),
            ("qa.image_dim", a.image_dim, p.feature_dim, "perception.feature_dim"),
            ("qa.image_positions", a.image_positions, p.feature_positions, "perception.feature_positions"),
            ("navigator.use_mind", n.use_mind, self.variant == "mind", "variant == 'mind'"),
            ("qa.use_vision", a.use_vision, self.variant != "blindfold", "variant != 'blindfold'"),
            ("qa.question.vocab_size", a.question.vocab_size, q.vocab_size, "question.vocab_size"),
        ]
        for field, got, want, what in links:
            if got != want:
                checks.bad(self, field, f"must equal {what} = {want!r}", got)

    @property
    def image_size(self) -> int:
        return self.perception.image_size

    @property
    def uses_mind(self) -> bool:
        return self.variant == "mind"

    @property
    def models(self) -> tuple[str, ...]:
        """The models this variant has (VARIANT_MODELS), in MODEL_NAMES order."""
        return VARIANT_MODELS[self.variant]

    @classmethod
    def create(cls, variant: str = "mind", *, vocab_size: int = QuestionConfig.vocab_size,
               num_answers: int = QAConfig.num_answers, max_len: int = QuestionConfig.max_len,
               image_size: int = 64, size: str = "paper") -> "AgentConfig":
        """Consistent sub-configs for a variant. size="paper": the paper's sizes (VAE latent 128,
        LSTM 512, 5 gaussians); size="small": narrow layers for tests and quick CPU runs. The
        vocabularies default to the dataset's (mindjax.data.vocab)."""
        if variant not in VARIANTS:
            checks.bad(cls, "variant", f"must be one of {list(VARIANTS)}", variant)
        if size not in SIZES:
            checks.bad(cls, "size", "must be 'paper' or 'small'", size)
        small = size == "small"
        latent = 32 if small else 128
        mind_hidden = 64 if small else 512
        q_hidden = 32 if small else 128
        per = PerceptionConfig(image_size=image_size, channels=(16, 32, 32, 64) if small else PerceptionConfig().channels)
        feat = per.feature_dim
        vae = VAEConfig(image_size=image_size, latent_dim=latent,
                        channels=(8, 16, 32, 32) if small else VAEConfig().channels)
        im = ImageryConfig(latent_dim=latent, hidden=mind_hidden)
        q = QuestionConfig(vocab_size=vocab_size, max_len=max_len, hidden=q_hidden, embed_dim=16 if small else 64,
                           kind="bow" if variant == "blindfold" else "lstm")
        nav = NavigatorConfig(image_dim=feat, image_embed_dim=32 if small else 128, question_dim=q_hidden, mind_dim=mind_hidden, use_mind=variant == "mind",
                              hidden=32 if small else 256, input_dim=32 if small else 256,
                              action_embed_dim=8 if small else 32, controller_hidden=32 if small else 256)
        qa = QAConfig(question=q, image_dim=feat, image_positions=per.feature_positions, num_answers=num_answers,
                      use_vision=variant != "blindfold")
        return cls(variant=variant, perception=per, vae=vae, imagery=im, question=q, navigator=nav, qa=qa)


@flax.struct.dataclass
class AgentCarry:
    policy: PolicyCarry
    imagery: Any  # (c, h) of the imagery LSTM
    frames: jax.Array  # (..., num_frames, F) features of the last frames seen, oldest first
    frame_mask: jax.Array  # (..., num_frames) bool


@flax.struct.dataclass
class AgentStep:
    action: jax.Array  # (...,) int32
    policy: PolicyOutput
    features: jax.Array  # (..., F) perception features of this step's frame
    mind: jax.Array  # (..., H) the imagery hidden state the planner read (zeros for pacman / blindfold)
    code: jax.Array  # (..., D) VAE code m_t of the frame (zeros unless mind)
    imagined: jax.Array  # (..., D) mean of the imagined m_{t+k} after (m_t, a_t) (zeros unless mind)


def _push(buffer, mask, x):
    """Shift a (..., N, F) buffer one slot older and put x (..., F) in the newest slot."""
    return (jnp.concatenate([buffer[..., 1:, :], x[..., None, :]], axis=-2),
            jnp.concatenate([mask[..., 1:], jnp.ones(mask.shape[:-1] + (1,), bool)], axis=-1))


@dataclasses.dataclass(frozen=True)
class Agent:
    config: AgentConfig = AgentConfig()
    zero_imagination: bool = False  # MIND's planner reads zeros instead of h_t (an evaluation control)

    def __post_init__(self):
        if not isinstance(self.zero_imagination, bool):
            raise ValueError(f"Agent.zero_imagination: must be a bool (got {self.zero_imagination!r})")
        if self.zero_imagination and not self.config.uses_mind:
            raise ValueError(f"Agent.zero_imagination: only a MIND agent has an imagination to zero "
                             f"(this one's AgentConfig.variant is {self.config.variant!r})")

    def model(self, name: str):
        """The named model (one of MODEL_NAMES) over its config in `self.config`."""
        if name not in MODEL_NAMES:
            raise ValueError(f"Agent.model: unknown model {name!r}; known: {list(MODEL_NAMES)}")
        return _MODEL_TYPES[name](getattr(self.config, name))

    perception = property(lambda self: self.model("perception"), doc="PerceptionCNN")
    vae = property(lambda self: self.model("vae"), doc="VAE")
    imagery = property(lambda self: self.model("imagery"), doc="ImageryModel")
    question = property(lambda self: self.model("question"), doc="QuestionEncoder (the navigator's)")
    navigator = property(lambda self: self.model("navigator"), doc="Navigator")
    qa = property(lambda self: self.model("qa"), doc="QAModel")

    def init(self, key, names=MODEL_NAMES) -> dict:
        """Fresh parameters of the named models (typed key; one subkey per model name, so a model's
        initial parameters do not depend on which others are initialised)."""
        return {n: self.model(n).init(jax.random.fold_in(key, MODEL_NAMES.index(n))) for n in names}

    # ------------------------------------------------------------------ per frame
    def view(self, frame):
        """What the agent sees of a camera Frame (fields (..., S, S, ...)): (..., S, S, C), its RGB and,
        with `perception.depth_input`, its depth (`perception.observation`). Every caller that hands
        a rendered frame to `features`, `code` or `act` builds it here."""
        return perception_lib.observation(frame.rgb, frame.depth, self.config.perception)

    def features(self, params, view):
        """Perception features (..., F) of views (..., S, S, C) (`view`); zeros for the blindfold agent."""
        if self.config.variant == "blindfold":
            return self.blind_features(view.shape[:-3])
        return self.perception.features(params["perception"], view)

    def blind_features(self, lead_shape) -> jax.Array:
        """What the blindfold agent sees of any frame: zero features (*lead_shape, F)."""
        return jnp.zeros(tuple(lead_shape) + (self.config.perception.feature_dim,), jnp.float32)

    def code(self, params, view):
        """The mental representation m_t: the VAE posterior mean (..., D) of views (..., S, S, C) or RGB
        frames (..., S, S, 3): the VAE reads the first three channels, the RGB, of either."""
        return self.vae.encode(params["vae"], view[..., :3])[0]

    def encode_question(self, params, tokens, token_mask):
        return self.question.encode(params["question"], tokens, token_mask)

    # ------------------------------------------------------------------ acting
    def initial_carry(self, batch_shape=()) -> AgentCarry:
        b = tuple(batch_shape)
        c = self.config
        return AgentCarry(policy=self.navigator.initial_carry(b), imagery=self.imagery.initial_carry(b),
                          frames=jnp.zeros(b + (c.qa.num_frames, c.perception.feature_dim), jnp.float32),
                          frame_mask=jnp.zeros(b + (c.qa.num_frames,), bool))

    def act(self, params, key, carry: AgentCarry, view, question_enc, greedy: bool = False,
            action: Optional[jax.Array] = None) -> tuple[AgentCarry, AgentStep]:
        """One primitive step from the view (..., S, S, C) of this step's frame (`view`). `action` (...,)
        teacher-forces the policy (an expert or scripted navigator driving the same agent: see
        `Navigator.policy_step`)."""
        c = self.config
        feats = self.features(params, view)
        frames, fmask = _push(carry.frames, carry.frame_mask, feats)
        lead = feats.shape[:-1]
        if c.uses_mind:
            mind = self.imagery.hidden(carry.imagery)
            if self.zero_imagination:
                mind = jnp.zeros_like(mind)
            code = self.code(params, view)
        else:
            mind = jnp.zeros(lead + (c.imagery.hidden,), jnp.float32)
            code = jnp.zeros(lead + (c.imagery.latent_dim,), jnp.float32)
        pcarry, pout = self.navigator.policy_step(params["navigator"], key, carry.policy, feats, question_enc,
                                                  mind if c.uses_mind else None, greedy=greedy, action=action)
        a = pout.action
        if c.uses_mind:
            icarry, mix = self.imagery.step(params["imagery"], carry.imagery, code, a)
            if c.imagery.stepping == "planner":  # held over the controller's repeats
                icarry = where_tree(pout.planned, icarry, carry.imagery)
            imagined = imagery_lib.mean(mix)
        else:
            icarry, imagined = carry.imagery, jnp.zeros_like(code)
        new = AgentCarry(policy=pcarry, imagery=icarry, frames=frames, frame_mask=fmask)
        return new, AgentStep(action=a, policy=pout, features=feats, mind=mind, code=code, imagined=imagined)

    def answer(self, params, carry: AgentCarry, tokens, token_mask):
        """QA logits (..., A) from the frames in the carry's buffer and the question tokens."""
        return self.qa.answer(params["qa"], carry.frames, carry.frame_mask, tokens, token_mask)

    def mental_image(self, params, imagined):
        """Decode imagined codes (..., D) to mental images (..., S, S, 3)."""
        return self.vae.decode(params["vae"], imagined)

    def answer_with_mental_image(self, params, frames, frame_mask, imagined, tokens, token_mask):
        """QA logits for the last 4 of the buffer's frames (..., num_frames, F) plus the mental
        image of `imagined` (..., D): the r_m input (`mindjax.train.episodes.rollout_planned_rewards`).
        A mental image is RGB only: a depth-input perception reads it with depth 0, the camera's
        "no hit", as nothing is known of its depth."""
        image = self.mental_image(params, imagined)
        view = perception_lib.observation(image, jnp.zeros(image.shape[:-1], jnp.float32), self.config.perception)
        feat = self.perception.features(params["perception"], view)
        frames, mask = with_mental_image(frames, frame_mask, feat)
        return self.qa.answer(params["qa"], frames, mask, tokens, token_mask)

    def imagery_states(self, params, codes, actions, planned=None):
        """The imagery hidden state the planner reads at each step of a sequence from an episode's
        start, as `act` teacher-forced with these actions gives it: h_t after (m_0, a_0) ..
        (m_{t-1}, a_{t-1}) (zeros at t = 0); with `imagery.stepping="planner"`, after those pairs only
        that lie at the planner's steps: `planned` (T, B) bool (a recorded rollout's), or, without it,
        the expert's rule (`expert_planner_steps`). codes (T, B, D), actions (T, B) -> (T, B, H)."""
        im, c = self.imagery, self.config
        if c.imagery.stepping == "action":
            steps = jnp.ones(actions.shape, bool)
        else:
            steps = expert_planner_steps(actions, c.navigator.max_repeats) if planned is None else planned

        def body(carry, x):
            m, a, s = x
            new, _ = im.step(params["imagery"], carry, m, a)
            return where_tree(s, new, carry), im.hidden(carry)

        return jax.lax.scan(body, im.initial_carry(actions.shape[1:]), (codes, actions, steps))[1]

    # ------------------------------------------------------------------ replay (losses)
    def replay(self, nav_params, question_enc, features, minds, actions, planned=None, with_hidden: bool = False):
        """The navigator's outputs (T, ...) along a fixed action sequence, with gradients: a scan of
        the teacher-forced `Navigator.policy_step`, the rollout's own step.

        features (T, B, F), minds (T, B, H), actions (T, B) int, question_enc (B, Q); planned (T, B)
        bool: where the planner chose the action (a recorded rollout's), or None for an expert's
        action sequence (the planner chooses where it must or where the action changes). The result's
        `planned` and `forced` are the planner's steps and those where the controller was not asked.
        With `with_hidden` (static) the result is (PolicyOutput, planner hidden states (T, B, hidden)):
        the state after each step, the one its planner update gave where `planned` (what the
        auxiliary heads read, `Navigator.aux_predictions`)."""
        nav = self.navigator
        use_mind = self.config.uses_mind
        T = actions.shape[0]
        plans = jnp.zeros(actions.shape, bool) if planned is None else planned

        def body(carry, x):
            f, m, a, plan = x
            carry, out = nav.policy_step(nav_params, None, carry, f, question_enc, m if use_mind else None,
                                         action=a, planned=None if planned is None else plan)
            return carry, ((out, nav.planner_hidden(carry.planner)) if with_hidden else out)

        return jax.lax.scan(body, nav.initial_carry(actions.shape[1:]), (features, minds, actions, plans), length=T)[1]
