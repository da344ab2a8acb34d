"""Fixed-gain PID baseline (SPEC §5): Eq. 29's controller with constant, tuned gains."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cmpo.control.gains import ACTION_LABELS, GainRanges, gains_to_action, load_gains

DEFAULT_GAINS_RESOURCE = "pid_gains_basic.json"


def default_gains_path() -> Path:
    """The shipped ``gains.json`` tuned on ``basic`` by ``cmpo tune-pid`` (SPEC §5)."""
    return Path(str(resources.files("cmpo.data").joinpath(DEFAULT_GAINS_RESOURCE)))


def default_gains() -> NDArray[np.float64]:
    """The shipped tuned gains in action order ``(Kp1, Kp2, Ki1, Ki2, Kd1, Kd2)``."""
    return load_gains(default_gains_path())


class FixedGainPID:
    """A gain controller that always returns the same gains (as an action).

    Args:
        gains: Six gains in action order; they must lie in the agent's action box.
        ranges: The env's gain ranges.
    """

    name = "pid"
    mode = "gains"

    def __init__(self, gains: ArrayLike | None = None, ranges: GainRanges | None = None) -> None:
        try:
            self.gains = default_gains() if gains is None else np.asarray(gains, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"gains={gains!r}: expected 6 numbers {ACTION_LABELS}") from None
        if ranges is not None and not isinstance(ranges, GainRanges):
            raise ValueError(f"ranges={ranges!r}: expected a GainRanges (or None: SPEC's box)")
        self._action = gains_to_action(self.gains, ranges or GainRanges()).astype(np.float32)

    def reset(self) -> None:
        """Nothing to reset."""

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.float32]:
        """The constant action."""
        return self._action
