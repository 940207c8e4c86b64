"""An experiment's verdict on a claim ('a beats b') follows from the two means and their spreads
over seeds: the sign of the gap says supported or not, and a gap within the larger standard
deviation is marked so; the report line carries the verdict the results hold."""

import pytest

from mindjax.experiments.common import claims_markdown, compare, mean_std


def expected_verdict(a, b, higher_is_better):
    """The verdict written out from its definition, apart from `compare`."""
    if a["mean"] is None or b["mean"] is None:
        return "untested (no valid episodes)"
    gap = a["mean"] - b["mean"] if higher_is_better else b["mean"] - a["mean"]
    within = abs(gap) <= max(a["std"] or 0.0, b["std"] or 0.0)
    if gap > 0:
        return "weakly supported (within one std)" if within else "supported"
    return "not supported (within one std)" if within else "not supported"


CASES = [  # (a's seeds, b's seeds, higher is better) -> every verdict, both directions of "better"
    ([0.50, 0.52, 0.54], [0.30, 0.31, 0.32], True),   # clear win
    ([0.50, 0.52, 0.54], [0.30, 0.31, 0.32], False),  # the same numbers where lower is better: clear loss
    ([0.40, 0.60], [0.45, 0.50], True),                # a ahead by less than its spread
    ([0.40, 0.60], [0.55, 0.56], True),                # a behind by less than its spread
    ([1.9, 2.0, 2.1], [1.2, 1.3, 1.1], False),         # d_T: a farther from the target by more than the spread
    ([1.2, 1.3, 1.1], [1.9, 2.0, 2.1], False),         # d_T: a nearer
    ([0.3], [0.3], True),                              # a tie is not support
]


@pytest.mark.parametrize("a_seeds, b_seeds, higher_is_better", CASES)
def test_the_verdict_follows_the_gap_and_the_spread(a_seeds, b_seeds, higher_is_better):
    a, b = mean_std(a_seeds), mean_std(b_seeds)
    c = compare("a beats b", "A", a, "B", b, higher_is_better)
    assert c["verdict"] == expected_verdict(a, b, higher_is_better)
    assert c["gap"] == pytest.approx((a["mean"] - b["mean"]) * (1 if higher_is_better else -1))
    (line,) = claims_markdown([c])
    assert line.startswith(f"- **{c['verdict']}** — a beats b: A ")


def test_every_verdict_is_reached_and_missing_numbers_are_untested():
    got = {compare("c", "A", mean_std(a), "B", mean_std(b), hib)["verdict"] for a, b, hib in CASES}
    assert got == {"supported", "not supported", "weakly supported (within one std)",
                   "not supported (within one std)"}
    none = {"mean": None, "std": None}
    assert compare("c", "A", none, "B", mean_std([0.1]))["verdict"] == "untested (no valid episodes)"
    assert compare("c", "A", mean_std([0.1]), "B", none)["verdict"] == "untested (no valid episodes)"
