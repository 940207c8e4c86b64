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

