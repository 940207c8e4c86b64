"""An experiment's claim ('a beats b') carries the paired difference of its two rows' per-episode
values, its 95% interval and the verdict read from it (`mindjax.eval.intervals`); the report line
shows them; rows evaluated on other questions are refused."""

import numpy as np
import pytest

from mindjax.eval.intervals import PairingError, paired_difference, verdict
from mindjax.experiments.common import claims_markdown, compare, episode_file, records_from_file, summarise


def _records(seed_means, q=60, shift_q=0, rng_seed=0):
    """Records (one per seed) of a row whose seed s ends d_T = mean_s + the question's difficulty."""
    rng = np.random.default_rng(rng_seed)
    difficulty = np.random.default_rng(99).uniform(0, 2, q)
    out = []
    for m in seed_means:
        d = difficulty + m + rng.normal(0, 0.02, q)
        out.append({"aggregate": {}, "episodes": {
            "question": (np.arange(q) + shift_q).tolist(), "level": (np.arange(q) % 3).tolist(),
            "valid": [True] * q, "d_T": d.tolist(), "success": (d < 1.0).astype(float).tolist()}})
    return out


def expected(a, b, metric, level, higher):
    """The claim written out from its definition, apart from `compare`."""
    d = paired_difference([r["episodes"] for r in a], [r["episodes"] for r in b], metric, level, higher)
    return d["verdict"], d["interval"]


@pytest.mark.parametrize("a_means, b_means, higher, want", [
    ([0.50, 0.52, 0.54], [0.80, 0.81, 0.82], False, "supported"),    # d_T: a nearer on every question
    ([0.50, 0.52, 0.54], [0.80, 0.81, 0.82], True, "contradicted"),  # the same numbers where higher is better
    ([0.2, 0.9], [0.5, 0.6], False, "tie"),                          # a's seeds disagree: within the noise
])
def test_a_claim_carries_the_paired_difference_and_its_verdict(a_means, b_means, higher, want):
    a, b = _records(a_means), _records(b_means, rng_seed=1)
    c = compare("a beats b", "A", a, "B", b, "d_T", "all", higher_is_better=higher)
    assert c["verdict"] == want == expected(a, b, "d_T", "all", higher)[0]
    assert c["interval"] == expected(a, b, "d_T", "all", higher)[1]
    assert c["difference"] == pytest.approx(np.mean(a_means) - np.mean(b_means), abs=0.01)
    assert verdict(c["interval"], higher) == c["verdict"]
    (line,) = claims_markdown([c])
    lo, hi = c["interval"]
    assert line == (f"- **{want}** — a beats b: A {c['a']['mean']:.3f} vs B {c['b']['mean']:.3f}; "
                    f"difference {c['difference']:.3f} [{lo:.3f}, {hi:.3f}]")


def test_rows_of_other_questions_are_refused_and_the_file_round_trips():
    a, b = _records([0.5, 0.6]), _records([0.5], shift_q=3)
    with pytest.raises(PairingError, match="different episodes"):
        compare("c", "A", a, "B", b, "d_T")
    with pytest.raises(PairingError, match="rows/B"):
        episode_file({"rows": {"A": a, "B": b}})
    c = _records([0.7, 0.8, 0.9])
    f = episode_file({"rows": {"A": a, "C": c}})
    back = records_from_file(f, "rows")
    assert summarise(back, ("d_T",)) == summarise({"A": a, "C": c}, ("d_T",))
    s = summarise({"A": a}, ("d_T", "success"))["A"]
    assert set(s) == {"T-10", "T-30", "T-50", "all"} and s["all"]["d_T"]["n"] == 2 * 60
    lo, hi = s["all"]["d_T"]["interval"]
    assert lo < s["all"]["d_T"]["mean"] < hi
