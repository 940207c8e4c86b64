"""The checks every config and public function shares: one way to name a bad field.

    def __post_init__(self):                       # a frozen dataclass config
        checks.positive_int(self, "steps", "batch_size")
        checks.number(self, "lr", "grad_clip")     # finite and > 0
        checks.one_of(self, "split", ("train", "val", "test"))

Every error is a ValueError that reads `<Config>.<field>: <why> (got <value>)`, so a user sees
which field of which config to change (a nested field is named by its path, e.g.
`AgentConfig.vae.image_size`).
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

_UNSET = object()


def bad(config: Any, field: str, why: str, value: Any = _UNSET):
    """Raise the ValueError of a config field. `config` is the instance (or, before there is one,
    its class); `value` defaults to the field's value on the instance."""
    name = config.__name__ if isinstance(config, type) else type(config).__name__
    if value is _UNSET:
        value = getattr(config, field)
    raise ValueError(f"{name}.{field}: {why} (got {value!r})")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def positive_int(config: Any, *fields: str) -> None:
    for f in fields:
        if not (_is_int(getattr(config, f)) and getattr(config, f) > 0):
            bad(config, f, "must be a positive integer")


def non_negative_int(config: Any, *fields: str) -> None:
    for f in fields:
        if not (_is_int(getattr(config, f)) and getattr(config, f) >= 0):
            bad(config, f, "must be an integer >= 0")


def positive_ints(config: Any, field: str, min_len: int = 1, exact_len: Optional[int] = None) -> None:
    v = getattr(config, field)
    if not isinstance(v, tuple) or not all(_is_int(c) and c > 0 for c in v):
        bad(config, field, "must be a tuple of positive integers")
    if exact_len is not None and len(v) != exact_len:
        bad(config, field, f"must hold exactly {exact_len} entries")
    if len(v) < min_len:
        bad(config, field, f"must hold at least {min_len} entries")


def number(config: Any, *fields: str, allow_zero: bool = False) -> None:
    """Each field a finite int or float, > 0 (>= 0 with `allow_zero`)."""
    for f in fields:
        v = getattr(config, f)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if not (ok and (v >= 0 if allow_zero else v > 0)):
            bad(config, f, "must be a finite number " + (">= 0" if allow_zero else "> 0"))


def boolean(config: Any, *fields: str) -> None:
    for f in fields:
        if not isinstance(getattr(config, f), bool):
            bad(config, f, "must be a bool")


def one_of(config: Any, field: str, choices: Sequence) -> None:
    if getattr(config, field) not in choices:
        bad(config, field, f"must be one of {list(choices)}")


def is_concrete(x) -> bool:
    """True when x is a concrete value (not traced under jit/vmap/grad/scan): only those can be
    checked for bad values at call time."""
    import jax

    return not isinstance(x, jax.core.Tracer)
