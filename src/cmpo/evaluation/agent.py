"""A trained agent as an evaluation controller (``cmpo evaluate --controller agent``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cmpo.agents.sac import SAC
from cmpo.control.gains import GainRanges
from cmpo.evaluation.rollout import Controller


class AgentController:
    """The deterministic policy ``tanh(μ(s))`` of a trained SAC agent, scheduling the gains."""

    name = "agent"
    mode = "gains"

    def __init__(self, agent: SAC, run: Path | None = None) -> None:
        self.agent = agent
        self.run = run

    def reset(self) -> None:
        """The policy is memoryless."""

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.float32]:
        """The gains the agent chooses for ``obs``."""
        return self.agent.act(np.asarray(obs, dtype=np.float32), deterministic=True)


def load_agent_controller(run: Path, gains: GainRanges | None = None) -> Controller:
    """The trained agent of run folder ``run`` (its ``agent.pt`` or latest checkpoint).

    ``gains`` is the gain box of the task it will act in: it must be the run's own, since an
    agent's actions mean gains only in the box it was trained in.
    """
    from cmpo.engine.run import RunError, arm_controller, load_agent

    config, agent = load_agent(run)
    if not config.is_arm:
        raise RunError(
            f"run {str(run)!r} was trained on {config.env!r}, not on the arm: it sets no gains"
        )
    if gains is not None and gains != config.task.gain_ranges:
        raise RunError(
            f"the task's gain box {gains} differs from the box {config.task.gain_ranges} that "
            f"{run} was trained in: an agent's actions mean gains only in its own box"
        )
    return arm_controller(AgentController(agent, run), config)
