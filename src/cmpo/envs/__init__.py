"""Environments: the arm's dynamics, trajectories, the tracking env and its variants."""


def register_envs() -> None:
    """Register ``cmpo/ManipulatorTracking-v0`` (idempotent)."""
