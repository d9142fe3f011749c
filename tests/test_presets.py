"""seqsoac_jax.presets: the `thesis` presets are the thesis's hyperparameter tables, and the `fast`
and `gpu` presets change only what they say they change."""

import dataclasses
import json

import numpy as np
import pytest

from seqsoac_jax.config import to_json
from seqsoac_jax.presets import preset

# Tables 4.5-4.9 (bring_ball) and 4.14-4.18 (door), per option in chain order; γ from Sections
# 4.1.4 and 4.2.4, τ from the critic tables. The grasp options have no actor (α 0; their
# actor rate is unused).
OPTIONS_TABLES = {
    "bring_ball": dict(
        gamma=0.98,
        tau=5e-3,
        actor_hidden=(200, 100),
        alpha=(1e-4, 0.0, 1e-3),
        critic_hidden=(300, 200),
        critic_lr=(3e-5, 3e-5, 3e-5),
        termination_hidden=(200, 200),
        termination_lr=(5e-7, 5e-7, 5e-7),
        kappa=(0.5, 0.5, 0.5),
    ),
    "door": dict(
        gamma=0.95,
        tau=5e-3,
        actor_hidden=(200, 200),
        alpha=(1e-4, 0.0, 1e-3),
        critic_hidden=(300, 200),
        critic_lr=(1e-4, 1e-4, 3e-5),
        termination_hidden=(200, 200),
        termination_lr=(5e-7, 5e-7, 5e-7),
        kappa=(0.5, 0.5, 0.5),
    ),
}
LEARNED_ACTOR_LR = {"bring_ball": (5e-4, 5e-4), "door": (1e-3, 3e-4)}  # reach, place / pull
SAC_TABLES = {  # Tables 4.8, 4.9 and 4.17, 4.18
    "bring_ball": dict(
        gamma=0.98,
        tau=5e-3,
        actor_hidden=(200, 100),
        actor_lr=5e-4,
        alpha=1e-3,
        critic_hidden=(300, 200),
        critic_lr=3e-5,
    ),
    "door": dict(
        gamma=0.95,
        tau=5e-3,
        actor_hidden=(300, 200),
        actor_lr=3e-4,
        alpha=1e-3,
        critic_hidden=(300, 200),
        critic_lr=3e-5,
    ),
}


@pytest.mark.parametrize("env", ["bring_ball", "door"])
@pytest.mark.parametrize("execution", ["options-chain", "option-critic", "sac"])
def test_thesis_presets_are_the_hyperparameter_tables(env, execution):
    cfg = preset(env, "thesis", execution)
    assert cfg.execution == execution
    table = SAC_TABLES[env] if execution == "sac" else OPTIONS_TABLES[env]
    for name, value in table.items():
        if name == "kappa" and execution == "option-critic":
            value = (0.0, 0.0, 0.0)  # Chapter 4: option-critic omits termination entropy
        assert getattr(cfg, name) == value, name
    if execution != "sac":
        reach, _, last = cfg.actor_lr
        assert (reach, last) == LEARNED_ACTOR_LR[env]


@pytest.mark.parametrize("env", ["bring_ball", "door"])
@pytest.mark.parametrize("execution", ["options-chain", "option-critic", "sac"])
def test_fast_and_gpu_presets_change_only_what_they_name(env, execution):
    thesis = dataclasses.asdict(preset(env, "thesis", execution))
    fast = dataclasses.asdict(preset(env, "fast", execution))
    gpu = dataclasses.asdict(preset(env, "gpu", execution))
    changed = lambda cfg: {k for k in thesis if cfg[k] != thesis[k]}  # noqa: E731
    assert changed(fast) == {"buffer_size", "learning_starts"}
    assert (fast["buffer_size"], fast["learning_starts"]) == (200_000, 1_000)

    def per_option(x):
        return x if isinstance(x, tuple) else (x,)

    # 10x the thesis's critic and termination rates, exactly as printed (a config.json shows
    # 0.0003, not 0.00030000000000000003); actor rates capped at 3e-4.
    critic = {"bring_ball": (3e-4,) * 3, "door": (1e-3, 1e-3, 3e-4)}[env]
    assert per_option(gpu["critic_lr"]) == ((3e-4,) if execution == "sac" else critic)
    assert set(per_option(gpu["termination_lr"])) == {5e-6}
    capped = tuple(min(r, 3e-4) for r in per_option(thesis["actor_lr"]))
    assert per_option(gpu["actor_lr"]) == capped
    assert (gpu["batch_size"], gpu["updates_per_step"]) == (1024, 4)
    allowed = {"batch_size", "updates_per_step", "actor_lr", "critic_lr", "termination_lr"}
    assert changed(gpu) - {"buffer_size", "learning_starts"} <= allowed


def test_unknown_preset_and_override_names_are_refused():
    with pytest.raises(ValueError, match="no preset 'huge' for env 'door'; known for it"):
        preset("door", "huge", "sac")
    with pytest.raises(ValueError, match=r"unknown agent settings \['batchsize'\]"):
        preset("bring_ball", "thesis", "sac", batchsize=512)


def test_an_integer_for_a_float_setting_is_that_float():
    """`--override gamma=1` gives the float the config holds (and records), as `gamma=1.0`."""
    agent = preset("door", "thesis", "sac", gamma=1, batch_size=64)
    assert isinstance(agent.gamma, float) and agent.gamma == 1.0
    assert isinstance(agent.batch_size, int)
    # A numpy scalar (a sweep's np.arange) is a number like any other; a bool is not one.
    from_numpy = preset("door", "thesis", "sac", batch_size=np.int64(64), tau=np.float32(0.25))
    assert type(from_numpy.batch_size) is int and type(from_numpy.tau) is float
    assert json.loads(to_json(from_numpy))["AgentConfig"]["batch_size"] == 64
    with pytest.raises(ValueError, match=r"AgentConfig\.batch_size must be an integer, got True"):
        preset("door", "thesis", "sac", batch_size=True)
