"""Shared fixtures."""

import pytest

from cmpo.envs.tracking_env import ManipulatorTrackingEnv


@pytest.fixture
def basic_env_factory():
    """Build an unwrapped single env on ``basic`` with config overrides."""

    def make(**overrides):
        return ManipulatorTrackingEnv(**overrides)

    return make
