"""Simulation: the ray-cast camera, MJX agent physics and the functional EQA environment."""

from mindjax.sim.camera import SEG_CEILING, SEG_FLOOR, SEG_VOID, CameraConfig, Frame, camera_rays, render
from mindjax.sim.env import AutoResetWrapper, EnvConfig, Episode, EQAEnv, State, make_episode, random_episodes, stack
from mindjax.actions import ACTION_NAMES, FORWARD, NUM_ACTIONS, STOP, TURN_LEFT, TURN_RIGHT, Action
from mindjax.sim.physics import Physics, PhysicsConfig

__all__ = [
    "ACTION_NAMES", "Action", "FORWARD", "NUM_ACTIONS", "SEG_CEILING", "SEG_FLOOR", "SEG_VOID", "STOP", "TURN_LEFT",
    "TURN_RIGHT", "AutoResetWrapper", "CameraConfig", "EQAEnv", "EnvConfig", "Episode", "Frame", "Physics",
    "PhysicsConfig", "State", "camera_rays", "make_episode", "random_episodes", "render", "stack",
]
