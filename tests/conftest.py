"""Shared fixtures."""

import pytest
import torch

from cmpo.envs.tracking_env import ManipulatorTrackingEnv

# One thread, as the entry points do: two threads collapse ~7x on a 2-core machine whose
# other core is busy.
torch.set_num_threads(1)


@pytest.fixture
def basic_env_factory():
    """Build an unwrapped single env on ``basic`` with config overrides."""

    def make(**overrides):
        return ManipulatorTrackingEnv(**overrides)

    return make
