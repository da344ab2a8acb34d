"""Values computed per stored transition of a replay buffer, kept until they go stale.

CMPO's agent batches need, for every sampled transition, numbers that depend only on the
transition and on networks that change at the model frequency (the forward error of Eq. 17,
the world model's reward for Eq. 20). Recomputing them for every batch costs a quarter of a
CMPO run; a :class:`RowMemo` computes each once per stored transition and network version.

An entry is valid while the row still holds the transition it was computed for (its
:meth:`~cmpo.replay.ReplayBuffer.serials` number) and :meth:`RowMemo.invalidate` has not been
called since. Stale rows of a request are computed together, in one call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from cmpo.replay import ReplayBuffer

#: Serial of a row with no valid entry.
_NONE = -1


class RowMemo:
    """``width`` float32 values per storage row of ``buffer``, computed on first request.

    Args:
        buffer: The buffer whose rows the values belong to.
        width: Values per row.

    Example:
        >>> buf = ReplayBuffer(8, obs_shape=(1,), action_shape=(1,))
        >>> for r in range(3):
        ...     buf.add([float(r)], [0.0], 0.0, [0.0], terminated=False, truncated=False)
        >>> calls = []
        >>> def double(rows):
        ...     calls.append(rows.tolist())
        ...     return 2.0 * buf.gather(rows).obs
        >>> memo = RowMemo(buf, width=1)
        >>> memo.get(np.array([2, 0, 2]), double).ravel().tolist()
        [4.0, 0.0, 4.0]
        >>> memo.get(np.array([0, 1]), double).ravel().tolist(), calls
        ([0.0, 2.0], [[0, 2], [1]])
    """

    def __init__(self, buffer: ReplayBuffer, width: int) -> None:
        if width < 1:
            raise ValueError(f"width={width!r}: expected an int >= 1")
        self.buffer = buffer
        self.width = width
        self._values = np.zeros((0, width), dtype=np.float32)
        self._serials = np.zeros(0, dtype=np.int64)

    def invalidate(self) -> None:
        """Mark every entry stale (the networks the values came from have changed)."""
        self._serials[:] = _NONE

    def get(
        self, idx: np.ndarray, compute: Callable[[np.ndarray], torch.Tensor | np.ndarray]
    ) -> torch.Tensor:
        """Values of rows ``idx``, ``[len(idx), width]``; ``compute(rows)`` fills stale ones.

        ``compute`` receives the sorted unique stale rows and returns their values as
        ``[len(rows), width]`` (or ``[len(rows)]`` when ``width`` is 1).
        """
        size = len(self.buffer)
        self._grow(size)
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size and not (0 <= idx.min() and idx.max() < size):
            raise ValueError(
                f"rows {idx.min()}…{idx.max()} requested: expected rows in [0, {size}), the "
                "buffer's filled part"
            )
        serials = self.buffer.serials(idx)
        stale = self._serials[idx] != serials
        if stale.any():
            rows = np.unique(idx[stale])
            values = compute(rows)
            values = values.numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
            self._values[rows] = values.reshape(len(rows), self.width)
            self._serials[rows] = self.buffer.serials(rows)
        return torch.from_numpy(self._values.take(idx, axis=0))

    def _grow(self, size: int) -> None:
        old = self._serials.shape[0]
        if size <= old:
            return
        new = min(max(size, 2 * old), self.buffer.capacity)
        values = np.zeros((new, self.width), dtype=np.float32)
        values[:old] = self._values
        serials = np.full(new, _NONE, dtype=np.int64)
        serials[:old] = self._serials
        self._values, self._serials = values, serials

    def state_dict(self) -> dict[str, Any]:
        """The valid entries as tensors (``torch.load(weights_only=True)`` reads them)."""
        n = len(self.buffer)
        self._grow(n)
        return {
            "values": torch.from_numpy(self._values[:n].copy()),
            "serials": torch.from_numpy(self._serials[:n].copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s entries (for the same buffer, restored beside it)."""
        values = np.asarray(state["values"], dtype=np.float32)
        serials = np.asarray(state["serials"], dtype=np.int64)
        if values.shape != (serials.shape[0], self.width) or serials.shape[0] > len(self.buffer):
            raise ValueError(
                f"memo state of {serials.shape[0]} rows × {values.shape[1:]} values: expected at "
                f"most {len(self.buffer)} rows (the buffer's) × ({self.width},)"
            )
        self._values = np.zeros((0, self.width), dtype=np.float32)
        self._serials = np.zeros(0, dtype=np.int64)
        self._grow(len(self.buffer))
        self._values[: len(values)] = values
        self._serials[: len(serials)] = serials
