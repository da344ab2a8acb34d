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

    def __init__(self, agent: SAC, run: Path | None = None, expects: str = "") -> None:
        self.agent = agent
        self.run = run
        self.expects = expects  # what a caller passes, for the error of a wrong observation

    def reset(self) -> None:
        """The policy is memoryless."""

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.float32]:
        """The gains the agent chooses for ``obs``."""
        o = np.asarray(obs, dtype=np.float32)
        if o.shape[-1:] != self.agent.obs_shape and self.expects:
            raise ValueError(
                f"the agent of {self.run} reads {self.agent.obs_dim} inputs, and this "
                f"observation makes {o.shape[-1] if o.ndim else 1}: {self.expects}"
            )
        return self.agent.act(o, deterministic=True)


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
    task = config.task
    raw = "(q, q_d, q̇, q̇_d)" + (" with the integral I appended" if task.observe_integral else "")
    expects = f"pass the arm's observation {raw}, {8 + 2 * task.observe_integral} values" + (
        "; the controller adds the 4 tracking-error inputs to them"
        if task.agent_inputs == "errors"
        else ""
    )
    return arm_controller(AgentController(agent, run, expects), config)
