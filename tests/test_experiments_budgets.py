"""Every experiment budget's overrides make a valid training config for every variant it trains,
so a misspelt or ill-typed override fails here, not minutes into `table1 --budget cpu`."""

import pytest

from mindjax.experiments.common import BUDGETS
from mindjax.train.config import load_config


@pytest.mark.parametrize("name", sorted(BUDGETS))
@pytest.mark.parametrize("variant", ["blindfold", "pacman", "mind"])
def test_a_budgets_overrides_load(name, variant):
    b = BUDGETS[name]
    cfg = load_config(variant, size=b.size, overrides=b.overrides)
    for key, want in b.overrides.items():
        got = cfg
        for part in key.split("."):
            got = getattr(got, part)
        assert got == (tuple(want) if isinstance(want, list) else want), key



def test_seeds_and_limit_replace_the_budget_s_and_bad_ones_are_named():
    from mindjax.experiments.common import budget

    b = budget("cpu", seeds=[0, 1, 2, 3, 4], limit=50)
    assert b.seeds == (0, 1, 2, 3, 4) and b.eval_limit == 50
    assert b.steps == BUDGETS["cpu"].steps and BUDGETS["cpu"].seeds == (0, 1, 2)  # the table is not changed
    assert budget("cpu") is BUDGETS["cpu"]
    for bad in ([], [1, 1], [-1]):
        with pytest.raises(ValueError, match="--seeds"):
            budget("cpu", seeds=bad)
    with pytest.raises(ValueError, match="--limit"):
        budget("cpu", limit=0)


def test_every_lever_of_the_levers_experiment_loads():
    from mindjax.experiments import levers

    for prefix, variant, stages, source, extra in levers.NAVIGATORS.values():
        load_config(variant, size="small", overrides={**BUDGETS["cpu"].overrides, **extra})
    for extra in (levers.DEPTH, levers.OFF_TARGET):
        load_config("pacman", size="small", overrides={**BUDGETS["cpu"].overrides, **extra})
