"""robosuite's Door task with a Kinova Jaco (thesis Section 4.2) as a pure-functional MJX env."""

from envs.door.env import Door, DoorConfig

__all__ = ["Door", "DoorConfig"]
