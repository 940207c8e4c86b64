"""The paper's rewards (Sec. 3.3) as pure functions, and the switches of the reward ablation.

    final        r_f = 1 + lambda_f * max(N_max - n, 0)  if the answer is correct, else 0
                 (the QA model is called when the agent stops; n = actions executed)
    progressive  r_p = Dist(s_t) - Dist(s_{t+1})          (geodesic distance to the target)
    planned      r_m = P(o* | last 4 frames + mental image M_t) - P(o* | last 5 frames)
                 (at each planner step; o* the correct answer)

    R(s_t, a_t) = r_p + r_m (+ r_f at the last step T)

Each term can be switched off in `RewardConfig` (MIND(BC+A3C) -r_p, -r_m, -r_p -r_m); a
switched-off term is exactly 0. All functions broadcast over any batch shape and run under jit.
A switch may also be a traced boolean (`RewardConfig.with_switches`): the RL stages' updates take
the switches as inputs, so that one compiled program serves every variant of the ablation.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp

from mindjax import checks


SWITCHES = ("use_final", "use_progressive", "use_planned")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    use_final: bool = True  # r_f
    use_progressive: bool = True  # r_p
    use_planned: bool = True  # r_m (needs the MIND agent's mental images)
    # weight of the efficiency bonus in r_f. The paper does not state its value; 0.01 makes a
    # correct answer after n=0 actions worth 1.8 at N_max=80 (an assumption of this port)
    lambda_f: float = 0.01
    n_max: int = 80  # N_max, the paper's maximum number of actions

    def __post_init__(self):
        checks.boolean(self, "use_final", "use_progressive", "use_planned")
        checks.number(self, "lambda_f", allow_zero=True)
        checks.positive_int(self, "n_max")

    def switches(self) -> dict:
        """{field: bool array} of the three switches: what a jitted update takes as its input."""
        return {f: jnp.asarray(getattr(self, f), bool) for f in SWITCHES}

    def with_switches(self, values: dict) -> "RewardConfig":
        """A copy whose switches are `values` (traced booleans under jit, so not validated; the
        copy is only read inside the traced function, never hashed)."""
        if set(values) != set(SWITCHES):
            raise ValueError(f"RewardConfig.with_switches: expected the switches {list(SWITCHES)} (got {sorted(values)})")
        out = copy.copy(self)
        for f, v in values.items():
            object.__setattr__(out, f, v)
        return out

    def without(self, *terms: str) -> "RewardConfig":
        """The ablation config with the named terms ('r_f', 'r_p', 'r_m') switched off."""
        fields = {"r_f": "use_final", "r_p": "use_progressive", "r_m": "use_planned"}
        unknown = [t for t in terms if t not in fields]
        if unknown:
            raise ValueError(f"RewardConfig.without: unknown reward term(s) {unknown}; known: {sorted(fields)}")
        return dataclasses.replace(self, **{fields[t]: False for t in terms})


def final_reward(correct, n_actions, config: RewardConfig = RewardConfig()) -> jax.Array:
    """r_f: 1 + lambda_f * max(N_max - n, 0) where `correct`, else 0. correct bool (...), n_actions (...)."""
    correct = jnp.asarray(correct, bool)
    n = jnp.asarray(n_actions, jnp.float32)
    bonus = 1.0 + jnp.float32(config.lambda_f) * jnp.maximum(jnp.float32(config.n_max) - n, 0.0)
    return jnp.where(correct & config.use_final, bonus, 0.0).astype(jnp.float32)


def progressive_reward(dist_before, dist_after, config: RewardConfig = RewardConfig()) -> jax.Array:
    """r_p = Dist(s_t) - Dist(s_{t+1}): positive when the agent came closer to the target."""
    before = jnp.asarray(dist_before, jnp.float32)
    after = jnp.asarray(dist_after, jnp.float32)
    return jnp.where(config.use_progressive, before - after, 0.0).astype(jnp.float32)


def answer_probability(logits, answer) -> jax.Array:
    """P(o* | ...) = softmax(logits)[answer]. logits (..., num_answers), answer int (...)."""
    logits = jnp.asarray(logits, jnp.float32)
    answer = jnp.asarray(answer, jnp.int32)
    probs = jax.nn.softmax(logits, axis=-1)
    return jnp.take_along_axis(probs, answer[..., None], axis=-1)[..., 0]


def planned_reward(logits_with_mental, logits_frames, answer, config: RewardConfig = RewardConfig()) -> jax.Array:
    """r_m = P(o* | last 4 frames + M_t) - P(o* | last 5 frames).

    logits_with_mental: the QA logits (..., num_answers) for the last 4 frames plus the mental
    image (`mindjax.models.with_mental_image`); logits_frames: the QA logits for the last 5 frames;
    answer: the correct answer's index (...)."""
    lm = jnp.asarray(logits_with_mental, jnp.float32)
    lf = jnp.asarray(logits_frames, jnp.float32)
    if lm.shape != lf.shape:
        raise ValueError(f"planned_reward: logits_with_mental {lm.shape} and logits_frames {lf.shape} must have one shape")
    gain = answer_probability(lm, answer) - answer_probability(lf, answer)
    return jnp.where(config.use_planned, gain, 0.0).astype(jnp.float32)
