"""DM Control's manipulator bring_ball (thesis Section 4.1) as a pure-functional MJX env."""

from envs.bring_ball.env import BringBall, BringBallConfig, default_config
from envs.bring_ball.model import PHYSICS, export_model, load_model
from envs.bring_ball.observation import OBS_LAYOUT, OBS_SIZES

__all__ = [
    "OBS_LAYOUT",
    "OBS_SIZES",
    "PHYSICS",
    "BringBall",
    "BringBallConfig",
    "default_config",
    "export_model",
    "load_model",
]
