"""Intervals and verdicts (`mindjax.eval.intervals`): against SciPy's bootstrap where there is one
seed, and on made-up rows whose verdict is known: pairing over questions, resampling of seeds,
the claim's direction, and refusal of rows evaluated on different questions."""

import numpy as np
import pytest
from scipy import stats

from mindjax.eval.intervals import PairingError, bootstrap_mean, paired_difference, verdict

Q = 200  # questions, one episode each at T-10


def _run(values, questions=None, valid=None):
    values = np.asarray(values, np.float64)
    n = len(values)
    return {"question": np.arange(n) if questions is None else np.asarray(questions), "level": np.zeros(n, np.int64),
            "valid": np.ones(n, bool) if valid is None else np.asarray(valid), "d_T": values}


def _scipy_interval(*samples, paired):
    stat = (lambda a, b: np.mean(a - b)) if paired else (lambda a: np.mean(a))
    r = stats.bootstrap(samples, stat, paired=paired, vectorized=False, n_resamples=4000, method="percentile",
                        random_state=np.random.default_rng(1))
    return np.array([r.confidence_interval.low, r.confidence_interval.high])


def test_one_seed_agrees_with_scipys_bootstrap():
    rng = np.random.default_rng(0)
    base = rng.gamma(2.0, 1.0, Q)
    a, b = base + rng.normal(0.1, 0.3, Q), base
    got = paired_difference([_run(a)], [_run(b)], "d_T", "T-10", higher_is_better=False)
    ref = _scipy_interval(a, b, paired=True)
    width = ref[1] - ref[0]
    assert got["difference"] == pytest.approx(np.mean(a - b))
    np.testing.assert_allclose(got["interval"], ref, atol=0.1 * width)
    row = bootstrap_mean([_run(a)], "d_T", "T-10")
    ref = _scipy_interval(a, paired=False)
    np.testing.assert_allclose(row["interval"], ref, atol=0.1 * (ref[1] - ref[0]))
    assert row["interval"][0] < row["mean"] < row["interval"][1] and row["n"] == Q


def test_the_difference_is_paired_over_questions():
    """Question difficulty spreads both rows by +-2 m, A is 0.1 m nearer on every question: only a
    paired interval sees that (an unpaired one, SciPy's two-sample, holds 0)."""
    rng = np.random.default_rng(1)
    base = rng.uniform(0.0, 4.0, Q)
    a, b = base - 0.1 + rng.normal(0, 0.05, Q), base
    got = paired_difference([_run(a)], [_run(b)], "d_T", "T-10", higher_is_better=False)
    assert got["verdict"] == "supported"
    assert got["interval"][1] < 0 and got["interval"][1] - got["interval"][0] < 0.05
    unpaired = stats.bootstrap((a, b), lambda x, y: np.mean(x) - np.mean(y), n_resamples=2000, method="percentile",
                               random_state=np.random.default_rng(2), vectorized=False).confidence_interval
    assert unpaired.low < 0 < unpaired.high  # the same data without the pairing settles nothing


def test_seeds_are_resampled_too():
    """A's three seeds are 0.2, 0.5 and 0.8 m apart on every question; B sits 0.05 m above A's mean.
    Over questions alone A would win; with its seeds resampled it is a tie."""
    rng = np.random.default_rng(2)
    base = rng.uniform(1.0, 2.0, Q)
    a = [_run(base + s) for s in (0.2, 0.5, 0.8)]
    b = [_run(base + 0.55 + rng.normal(0, 0.01, Q)) for _ in range(3)]
    got = paired_difference(a, b, "d_T", "T-10", higher_is_better=False)
    assert got["difference"] == pytest.approx(-0.05, abs=0.01)
    assert got["verdict"] == "tie" and got["interval"][0] < -0.15 and got["interval"][1] > 0.1
    row = bootstrap_mean(a, "d_T", "T-10")
    assert row["interval"][1] - row["interval"][0] > 0.4  # the spread of the seeds, not of the questions


@pytest.mark.parametrize("shift, higher, expected", [
    (-0.3, False, "supported"),     # d_T: A nearer
    (+0.3, False, "contradicted"),  # d_T: A farther
    (+0.3, True, "supported"),      # success-like: A higher
    (-0.3, True, "contradicted"),
    (0.0, True, "tie"),
])
def test_the_verdict_reads_the_interval_in_the_claims_direction(shift, higher, expected):
    rng = np.random.default_rng(3)
    base = rng.uniform(0, 3, Q)
    noise = rng.normal(0, 0.1, Q)
    got = paired_difference([_run(base + shift + noise)], [_run(base + noise[::-1])], "d_T", "all",
                            higher_is_better=higher)
    assert got["verdict"] == expected
    assert got["difference"] == pytest.approx(shift, abs=0.05)
    lo, hi = got["interval"]
    assert lo <= got["difference"] <= hi


def test_verdict_from_an_interval():
    assert verdict([0.1, 0.3], True) == "supported" and verdict([0.1, 0.3], False) == "contradicted"
    assert verdict([-0.3, -0.1], False) == "supported" and verdict([-0.1, 0.2], True) == "tie"
    assert verdict([None, None], True).startswith("untested")


def test_invalid_episodes_are_left_out_and_none_valid_is_untested():
    a = _run([1.0, 2.0, 99.0, 3.0], valid=[True, True, False, True])
    b = _run([1.0, 1.0, -99.0, 1.0], valid=[True, True, False, True])
    got = paired_difference([a], [b], "d_T", "T-10")
    assert got["difference"] == pytest.approx(1.0) and got["a"]["n"] == 3
    none = _run([1.0, 2.0], valid=[False, False])
    assert paired_difference([none], [none], "d_T")["verdict"] == "untested (no valid episodes)"
    assert bootstrap_mean([none], "d_T")["mean"] is None


def test_rows_on_different_questions_are_refused_by_name():
    a, b = _run(np.zeros(10)), _run(np.zeros(10), questions=np.arange(10) + 5)
    with pytest.raises(PairingError, match=r"MIND .*PACMAN .*different episodes"):
        paired_difference([a], [b], "d_T", names=("PACMAN", "MIND"))
    with pytest.raises(PairingError):  # the seeds of one row too
        bootstrap_mean([a, b], "d_T")
    with pytest.raises(ValueError, match="metric 'spl'"):
        paired_difference([a], [a], "spl")
    with pytest.raises(ValueError, match="level"):
        paired_difference([a], [a], "d_T", "T-20")
