"""Pure-functional environments and their registry: `envs.make(name, **overrides)`.

`REGISTRY` maps a name to a factory `(**overrides) -> Env`; factories import their env lazily,
so importing `envs` stays cheap and an env's dependencies load only when it is made.

`make_simulated(name, physics, models)` is what commands call: MuJoCo envs take a physics config
and read their model from `models/<name>` (a folder of exported models, as
`python -m envs.bring_ball.model --export exported_models/bring_ball` writes; `$SEQSOAC_MODELS`
by default) where one is given, else from the installed dm_control / robosuite. The toy task
has neither setting.
"""

from __future__ import annotations

import os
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


SIMULATED = ("bring_ball", "door")  # envs with physics configs and exported model folders


def make_simulated(name: str, physics: str, models: str | None = None, **overrides: Any):
    """`make(name)` with a physics config and model folder where the env has them."""
    if name in SIMULATED:
        overrides["physics"] = physics
        models = models or os.environ.get("SEQSOAC_MODELS")
        if models:
            overrides["model_dir"] = os.path.join(models, name)
    return make(name, **overrides)


def make(name: str, **overrides: Any):
    """The env registered as `name`, with config fields replaced by `overrides`."""
    if name not in REGISTRY:
        raise ValueError(f"unknown env {name!r}; registered: {sorted(REGISTRY)}")
    return REGISTRY[name](**overrides)
