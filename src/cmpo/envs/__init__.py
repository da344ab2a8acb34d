"""Environments: the arm's dynamics, trajectories, the tracking env and its variants."""

import gymnasium as gym

ENV_ID = "cmpo/ManipulatorTracking-v0"


def register_envs() -> None:
    """Register ``cmpo/ManipulatorTracking-v0`` and its numpy-batched vector version.

    The env truncates itself after ``duration`` seconds (so the vector env shares the same
    time limit); no ``TimeLimit`` wrapper is registered.
    """
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="cmpo.envs.tracking_env:ManipulatorTrackingEnv",
        vector_entry_point="cmpo.envs.vector_env:ManipulatorTrackingVectorEnv",
    )
