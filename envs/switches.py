"""The toy sequential task of the thesis's Figure 3.2, Scenario 1 (Table 3.1), in pure JAX.

A point robot in the plane must turn on switch 1, then switch 2, then go to the flag. Five stages,
five options (Table 3.1): move to switch 1 (Φ1), turn it on (g2), move to switch 2 (Φ3), turn it on
(g4), move to the flag (Φ5); the composite potential is Eq. (3.2) and its maximum is 3.

Potentials are Φ = 1 - tanh(d) as in Section 3.3, with d set to 0 once the stage's switch is on (so
the potential of a finished reach stays put while the robot moves on). Switches latch: pressing
within `press_radius` turns a switch on for the rest of the episode.

Actions are [dx, dy, press] in [-1, 1]: the robot moves `speed` · (dx, dy) per step; press > 0
presses. Default actions (Section 3.4): the move options learn (dx, dy) with press fixed off; the
switch options are fixed entirely (no motion, press), so they have no actor.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.base import (
    Env,
    OptionSpec,
    State,
    layout_from_sizes,
    replace_config,
    transition_fields,
)
from seqsoac_jax.tasks import Gate, Potential, SequentialTask

OBS_LAYOUT = layout_from_sizes(
    [
        ("position", 2),
        ("to_switch_1", 2),
        ("switch_1_on", 1),
        ("to_switch_2", 2),
        ("switch_2_on", 1),
        ("to_flag", 2),
    ]
)


@dataclasses.dataclass(frozen=True)
class SwitchesConfig:
    arena: float = 0.5  # robot, switches and flag are placed uniformly in [-arena, arena]^2
    speed: float = 0.1
    press_radius: float = 0.1
    min_separation: float = 0.3  # between switches, flag and the robot's start
    episode_length: int = 80

    def __post_init__(self):
        for name in ("arena", "speed", "press_radius", "min_separation"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"SwitchesConfig.{name} must be positive, got {getattr(self, name)}"
                )
        if self.episode_length <= 0:
            raise ValueError(f"episode_length must be positive, got {self.episode_length}")


def _reach(target: str, done: str | None = None):
    def fn(s):
        d = jnp.linalg.norm(s[target] - s["position"])
        if done is not None:
            d = jnp.where(s[done] > 0.5, 0.0, d)
        return 1.0 - jnp.tanh(d)

    return fn


TASK = SequentialTask(
    [
        Potential(_reach("switch_1", "on_1"), "move_to_switch_1"),
        Gate(lambda s: s["on_1"], "switch_1_on"),
        Potential(_reach("switch_2", "on_2"), "move_to_switch_2"),
        Gate(lambda s: s["on_2"], "switch_2_on"),
        Potential(_reach("flag"), "move_to_flag"),
    ]
)


def _move_default(obs, stage_values):
    return jnp.array([0.0, 0.0, -1.0])


def _press_default(obs, stage_values):
    return jnp.array([0.0, 0.0, 1.0])


ALL = tuple(OBS_LAYOUT)
OPTIONS = (
    OptionSpec(
        "move_to_switch_1",
        (0, 1),
        _move_default,
        actor_inputs=("to_switch_1",),
        critic_inputs=ALL,
        termination_inputs=("to_switch_1", "switch_1_on"),
    ),
    OptionSpec(
        "turn_on_switch_1",
        (),
        _press_default,
        actor_inputs=(),
        critic_inputs=ALL,
        termination_inputs=("to_switch_1", "switch_1_on"),
    ),
    OptionSpec(
        "move_to_switch_2",
        (0, 1),
        _move_default,
        actor_inputs=("to_switch_2",),
        critic_inputs=ALL,
        termination_inputs=("to_switch_2", "switch_1_on", "switch_2_on"),
    ),
    OptionSpec(
        "turn_on_switch_2",
        (),
        _press_default,
        actor_inputs=(),
        critic_inputs=ALL,
        termination_inputs=("to_switch_2", "switch_2_on"),
    ),
    OptionSpec(
        "move_to_flag",
        (0, 1),
        _move_default,
        actor_inputs=("to_flag",),
        critic_inputs=ALL,
        termination_inputs=("to_flag", "switch_1_on", "switch_2_on"),
    ),
)


class Switches(Env):
    """Two switches and a flag (Figure 3.2, Scenario 1); see the module docstring."""

    task = TASK
    obs_layout = OBS_LAYOUT
    options = OPTIONS
    action_size = 3

    def __init__(self, config: SwitchesConfig | None = None, **overrides):
        self.config = replace_config(config or SwitchesConfig(), overrides, "Switches")
        self.episode_length = self.config.episode_length
        self.validate()

    def task_state(self, data: dict) -> dict:
        """The env's data is the task's state (positions and switch flags)."""
        return data

    def _observe(self, s) -> jax.Array:
        return jnp.concatenate(
            [
                s["position"],
                s["switch_1"] - s["position"],
                s["on_1"][None],
                s["switch_2"] - s["position"],
                s["on_2"][None],
                s["flag"] - s["position"],
            ]
        )

    def _sample_layout(self, key):
        """Start, switch 1, switch 2 and flag, `min_separation` apart (16 bounded draws)."""
        c = self.config
        cand = jax.random.uniform(key, (16, 4, 2), minval=-c.arena, maxval=c.arena)
        d = jnp.linalg.norm(cand[:, :, None] - cand[:, None, :], axis=-1)
        ok = jnp.all((d >= c.min_separation) | jnp.eye(4, dtype=bool), axis=(1, 2))
        return cand[jnp.argmax(ok)]  # the first valid draw (the first draw if none is)

    def reset(self, key: jax.Array) -> State:
        key, sub = jax.random.split(key)
        pts = self._sample_layout(sub)
        s = {
            "position": pts[0],
            "switch_1": pts[1],
            "switch_2": pts[2],
            "flag": pts[3],
            "on_1": jnp.zeros(()),
            "on_2": jnp.zeros(()),
        }
        values = self.task.stage_values(s)
        _, _, metrics = transition_fields(self.task, values, values)
        info = {
            "rng": key,
            "stage_values": values,
            "subtask_rewards": jnp.zeros_like(values),
            "count_cell": jnp.zeros((), jnp.int32),
        }
        return State(s, self._observe(s), jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        s = state.data
        action = jnp.clip(action, -1.0, 1.0)
        pos = jnp.clip(s["position"] + c.speed * action[:2], -c.arena - 0.2, c.arena + 0.2)
        press = action[2] > 0
        near_1 = jnp.linalg.norm(s["switch_1"] - pos) <= c.press_radius
        near_2 = jnp.linalg.norm(s["switch_2"] - pos) <= c.press_radius
        s_next = dict(
            s,
            position=pos,
            on_1=jnp.maximum(s["on_1"], (press & near_1).astype(jnp.float32)),
            on_2=jnp.maximum(s["on_2"], (press & near_2).astype(jnp.float32)),
        )
        values = state.info["stage_values"]
        values_next = self.task.stage_values(s_next)
        reward, subtask_rewards, metrics = transition_fields(self.task, values, values_next)
        info = dict(state.info, stage_values=values_next, subtask_rewards=subtask_rewards)
        return state.replace(
            data=s_next, obs=self._observe(s_next), reward=reward, metrics=metrics, info=info
        )


def render(data, size: int = 256, arena: float = 0.7) -> list:
    """Frames [H, W, 3] of a trajectory of `Switches` data (leading time axis), drawn with PIL."""
    import numpy as np
    from PIL import Image, ImageDraw

    data = {k: np.asarray(v) for k, v in data.items()}

    def px(p):
        return ((p[0] + arena) / (2 * arena) * size, (arena - p[1]) / (2 * arena) * size)

    def disc(draw, p, r, color):
        x, y = px(p)
        draw.ellipse([x - r, y - r, x + r, y + r], fill=color)

    frames = []
    for t in range(len(data["position"])):
        img = Image.new("RGB", (size, size), (245, 245, 245))
        draw = ImageDraw.Draw(img)
        for i in (1, 2):
            color = (40, 170, 60) if data[f"on_{i}"][t] > 0.5 else (200, 50, 50)
            disc(draw, data[f"switch_{i}"][t], 9, color)
            x, y = px(data[f"switch_{i}"][t])
            draw.text((x - 3, y - 6), str(i), fill=(255, 255, 255))
        fx, fy = px(data["flag"][t])
        draw.polygon([(fx, fy - 12), (fx + 12, fy - 7), (fx, fy - 2)], fill=(30, 90, 200))
        draw.line([(fx, fy - 12), (fx, fy + 6)], fill=(0, 0, 0), width=2)
        disc(draw, data["position"][t], 6, (20, 20, 20))
        frames.append(np.asarray(img))
    return frames
