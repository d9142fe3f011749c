"""Pure-functional environments and their registry: `envs.make(name, **overrides)`.

`REGISTRY` maps a name to a factory `(**overrides) -> Env`; factories import their env lazily,
so importing `envs` stays cheap and an env's dependencies load only when it is made.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def _bring_ball(**overrides: Any):
    from envs.bring_ball import BringBall

    return BringBall(**overrides)


def _switches(**overrides: Any):
    from envs.switches import Switches

    return Switches(**overrides)


def _door(**overrides: Any):
    from envs.door import Door

    return Door(**overrides)


REGISTRY: dict[str, Callable[..., Any]] = {
    "bring_ball": _bring_ball,
    "door": _door,
    "switches": _switches,
}


def make(name: str, **overrides: Any):
    """The env registered as `name`, with config fields replaced by `overrides`."""
    if name not in REGISTRY:
        raise ValueError(f"unknown env {name!r}; registered: {sorted(REGISTRY)}")
    return REGISTRY[name](**overrides)
