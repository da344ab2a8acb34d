"""Shared fixtures."""

import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch

from cmpo.engine.checkpoint import latest_checkpoint
from cmpo.envs.tracking_env import ManipulatorTrackingEnv

# One thread and subnormals flushed to zero, as every `cmpo` command sets them
# (`cmpo.cli.configure_torch`), so that no test depends on whether an earlier one ran `main`.
torch.set_num_threads(1)
torch.set_flush_denormal(True)


@pytest.fixture
def basic_env_factory():
    """Build an unwrapped single env on ``basic`` with config overrides."""

    def make(**overrides):
        return ManipulatorTrackingEnv(**overrides)

    return make


def kill_after_first_checkpoint(
    cmd: list[str], folder: Path, env: dict[str, str], delay: float = 0.25
) -> None:
    """Start ``cmd`` (a training into ``folder``) and SIGKILL it ``delay`` s after its first
    checkpoint, so that the kill lands in the middle of an episode."""
    proc = subprocess.Popen(cmd, env=env)
    try:
        deadline = time.time() + 120
        while latest_checkpoint(folder / "checkpoint") is None:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.time() < deadline
            time.sleep(0.02)
        time.sleep(delay)
        assert proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        proc.kill()
    assert not (folder / "summary.json").exists()
