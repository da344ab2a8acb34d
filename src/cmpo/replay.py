"""A preallocated numpy ring buffer of transitions for off-policy agents.

``terminated`` and ``truncated`` are stored separately (STYLE.md, convention 5): a time-limit
truncation is bootstrapped through, a termination (the arm diverged) is not. The critic's mask
(paper Eq. 9) reads ``Batch.terminated`` only.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cmpo.io import atomic_write, read_failure

__all__ = ["Batch", "ReplayBuffer", "concat_batches"]

# Keys of the arrays written by ``ReplayBuffer.save``; the counters travel beside them.
_ARRAY_KEYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")
_FORMAT_VERSION = 1


@dataclass(frozen=True)
class Batch:
    """A minibatch of transitions as float32 tensors with a leading batch axis ``B``."""

    obs: torch.Tensor
    """Observations ``s_t``, shape ``[B, *obs_shape]``."""
    action: torch.Tensor
    """Actions ``a_t`` in the environment's action space, shape ``[B, *action_shape]``."""
    reward: torch.Tensor
    """Rewards ``r_t``, shape ``[B]``."""
    next_obs: torch.Tensor
    """Next observations ``s_{t+1}`` (at an episode end the final one, not the reset one)."""
    terminated: torch.Tensor
    """1.0 where ``s_{t+1}`` is terminal (no bootstrap), else 0.0, shape ``[B]``."""
    truncated: torch.Tensor
    """1.0 where a time limit cut the episode at ``s_{t+1}`` (still bootstrapped), ``[B]``."""


class ReplayBuffer:
    """Fixed-capacity FIFO storage of ``(s, a, r, s', terminated, truncated)`` transitions.

    Arrays are allocated once; when full, the oldest transitions are overwritten.

    Args:
        capacity: Maximum number of transitions kept.
        obs_shape: Shape of one observation.
        action_shape: Shape of one action.

    Raises:
        ValueError: If ``capacity`` is not a positive integer or a shape has a negative entry.

    Example:
        >>> import numpy as np
        >>> buf = ReplayBuffer(100, obs_shape=(3,), action_shape=(1,))
        >>> buf.add(np.zeros(3), np.zeros(1), 1.0, np.ones(3), terminated=False, truncated=False)
        >>> len(buf)
        1
        >>> buf.sample(4, np.random.default_rng(0)).obs.shape
        torch.Size([4, 3])
    """

    def __init__(
        self, capacity: int, obs_shape: tuple[int, ...], action_shape: tuple[int, ...]
    ) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int | np.integer):
            raise ValueError(f"capacity must be a positive int, got {capacity!r}")
        if capacity <= 0:
            raise ValueError(f"capacity must be a positive int, got {capacity}")
        obs_shape = tuple(int(d) for d in obs_shape)
        action_shape = tuple(int(d) for d in action_shape)
        for name, shape in (("obs_shape", obs_shape), ("action_shape", action_shape)):
            if any(d < 0 for d in shape):
                raise ValueError(f"{name} must have non-negative entries, got {shape}")
        self.capacity = int(capacity)
        self.obs_shape = obs_shape
        self.action_shape = action_shape
        self._obs = np.zeros((self.capacity, *obs_shape), dtype=np.float32)
        self._next_obs = np.zeros((self.capacity, *obs_shape), dtype=np.float32)
        self._action = np.zeros((self.capacity, *action_shape), dtype=np.float32)
        self._reward = np.zeros(self.capacity, dtype=np.float32)
        # Flags are kept as float32 0/1 so that sampling is a plain gather, with no cast.
        self._terminated = np.zeros(self.capacity, dtype=np.float32)
        self._truncated = np.zeros(self.capacity, dtype=np.float32)
        self._pos = 0
        self._size = 0
        self._total_added = 0

    def __len__(self) -> int:
        """Number of transitions currently stored."""
        return self._size

    @property
    def total_added(self) -> int:
        """Number of transitions ever added, including overwritten ones."""
        return self._total_added

    def add(
        self,
        obs: Any,
        action: Any,
        reward: Any,
        next_obs: Any,
        terminated: Any,
        truncated: Any,
    ) -> None:
        """Store one transition, or a batch of them along a leading axis (vector envs).

        Whether the input is a single transition or a batch is decided by ``obs``: an array of
        ``obs_shape`` is one transition; ``(N, *obs_shape)`` is ``N`` of them, and every other
        argument must then carry the same leading ``N``.

        Args:
            obs: Observation(s) ``s_t``.
            action: Action(s) ``a_t`` as passed to the environment.
            reward: Reward(s) ``r_t``.
            next_obs: Next observation(s) ``s_{t+1}``; at an episode end, the final observation,
                not the reset one.
            terminated: Whether ``s_{t+1}`` is terminal (not bootstrapped).
            truncated: Whether the episode was cut by a time limit (bootstrapped).

        Raises:
            ValueError: If a shape does not match the buffer's shapes or the batch size, or
                an observation, action or reward is not finite (NaN, ±inf, or beyond
                float32's range).
        """
        with np.errstate(over="ignore"):
            obs_a = np.asarray(obs, dtype=np.float32)
        if obs_a.shape == self.obs_shape:
            single, n = True, 1
        elif obs_a.ndim == len(self.obs_shape) + 1 and obs_a.shape[1:] == self.obs_shape:
            single, n = False, obs_a.shape[0]
        else:
            raise ValueError(
                f"obs must have shape {self.obs_shape} or (N, *{self.obs_shape}), got {obs_a.shape}"
            )
        fields = {
            "obs": (obs_a, self.obs_shape, np.float32),
            "action": (action, self.action_shape, np.float32),
            "reward": (reward, (), np.float32),
            "next_obs": (next_obs, self.obs_shape, np.float32),
            "terminated": (terminated, (), np.bool_),
            "truncated": (truncated, (), np.bool_),
        }
        checked: dict[str, np.ndarray] = {}
        for name, (value, shape, dtype) in fields.items():
            with np.errstate(over="ignore"):  # a value beyond float32 is refused just below
                arr: np.ndarray = np.asarray(value, dtype=dtype)
            expected = shape if single else (n, *shape)
            if arr.shape != expected:
                raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
            checked[name] = arr.reshape(n, *shape)
            if dtype is np.float32 and not np.isfinite(arr).all():
                bad = int(np.flatnonzero(~np.isfinite(checked[name].reshape(n, -1)).all(1))[0])
                raise ValueError(
                    f"{name} of transition {bad} is not finite ({checked[name][bad].tolist()}; "
                    "as float32): a buffer holds finite transitions only, so that a NaN is "
                    "stopped where it enters, not in a later loss"
                )
        if n == 0:
            return
        if n > self.capacity:
            # Only the newest ``capacity`` rows survive; dropping the rest first keeps the ring
            # write below free of duplicate indices.
            skipped = n - self.capacity
            checked = {k: v[skipped:] for k, v in checked.items()}
            self._pos = (self._pos + skipped) % self.capacity
            self._total_added += skipped
            n = self.capacity
        idx = (self._pos + np.arange(n)) % self.capacity
        self._obs[idx] = checked["obs"]
        self._action[idx] = checked["action"]
        self._reward[idx] = checked["reward"]
        self._next_obs[idx] = checked["next_obs"]
        self._terminated[idx] = checked["terminated"]
        self._truncated[idx] = checked["truncated"]
        self._pos = (self._pos + n) % self.capacity
        self._size = min(self._size + n, self.capacity)
        self._total_added += n

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Draw ``batch_size`` transitions uniformly, with replacement.

        Args:
            batch_size: Number of transitions in the batch.
            rng: Source of randomness; the same generator state gives the same batch.

        Returns:
            A ``Batch`` of float32 CPU tensors.

        Raises:
            ValueError: If the buffer is empty or ``batch_size`` is not positive.
        """
        return self.gather(self.sample_indices(batch_size, rng))

    def sample_indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """The storage rows :meth:`sample` would draw (uniform, with replacement).

        ``gather(sample_indices(n, rng))`` is ``sample(n, rng)``, draw for draw.

        Raises:
            ValueError: If the buffer is empty or ``batch_size`` is not positive.
        """
        if self._size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer; add transitions first")
        if batch_size <= 0:
            raise ValueError(f"batch_size must be a positive int, got {batch_size}")
        return rng.integers(0, self._size, size=batch_size)

    def gather(self, idx: np.ndarray) -> Batch:
        """The transitions at storage rows ``idx`` (each in ``[0, len(self))``) as a ``Batch``."""
        # ``take`` copies (so the tensors never alias the ring) and is several times faster than
        # fancy indexing for a gather along the first axis.
        return Batch(
            obs=torch.from_numpy(self._obs.take(idx, axis=0)),
            action=torch.from_numpy(self._action.take(idx, axis=0)),
            reward=torch.from_numpy(self._reward.take(idx)),
            next_obs=torch.from_numpy(self._next_obs.take(idx, axis=0)),
            terminated=torch.from_numpy(self._terminated.take(idx)),
            truncated=torch.from_numpy(self._truncated.take(idx)),
        )

    def serials(self, idx: np.ndarray) -> np.ndarray:
        """Insertion numbers (int64) of the transitions now at storage rows ``idx``.

        The first transition ever added is number 0; overwritten ones count. A row's serial
        changes exactly when the ring overwrites it, so it identifies the stored transition
        (:class:`cmpo.replay_memo.RowMemo` keys its values by it).

        >>> buf = ReplayBuffer(2, obs_shape=(1,), action_shape=(1,))
        >>> for r in range(3):
        ...     buf.add([0.0], [0.0], r, [0.0], terminated=False, truncated=False)
        >>> buf.serials(np.array([0, 1])).tolist()  # row 0 was overwritten by the third add
        [2, 1]
        """
        rows = np.asarray(idx, dtype=np.int64)
        return self._total_added - 1 - (self._pos - 1 - rows) % self.capacity

    def newest(self, count: int) -> np.ndarray:
        """Storage rows of the newest ``min(count, len(self))`` transitions, oldest first.

        >>> buf = ReplayBuffer(3, obs_shape=(1,), action_shape=(1,))
        >>> for r in range(4):
        ...     buf.add([float(r)], [0.0], 0.0, [0.0], terminated=False, truncated=False)
        >>> buf.newest(2).tolist()  # the ring wrote the fourth transition into row 0
        [2, 0]
        """
        k = min(max(count, 0), self._size)
        return (self._pos - k + np.arange(k)) % self.capacity

    def keep_newest(self, count: int) -> None:
        """Forget every transition but the newest ``count`` (a model buffer's oldest rounds).

        The kept rows move to storage rows ``0 … count − 1`` in insertion order, so that
        sampling, :meth:`data` and :meth:`serials` read them as if only they had been stored
        (serials, and so :class:`~cmpo.replay_memo.RowMemo` entries, stay those of the
        transitions); ``total_added`` is unchanged.

        >>> buf = ReplayBuffer(3, obs_shape=(1,), action_shape=(1,))
        >>> for r in range(4):
        ...     buf.add([float(r)], [0.0], 0.0, [0.0], terminated=False, truncated=False)
        >>> buf.keep_newest(2)
        >>> len(buf), buf.data()["obs"].ravel().tolist(), buf.serials(np.array([0, 1])).tolist()
        (2, [2.0, 3.0], [2, 3])

        Raises:
            ValueError: If ``count`` is not in ``[0, len(self)]``.
        """
        if isinstance(count, bool) or not isinstance(count, int | np.integer):
            raise ValueError(f"count={count!r}: expected an int in [0, {self._size}]")
        if not 0 <= count <= self._size:
            raise ValueError(f"count={count!r}: expected an int in [0, {self._size}]")
        if count == self._size:
            return
        rows = self.newest(int(count))
        for key in _ARRAY_KEYS:
            store = getattr(self, f"_{key}")
            store[: rows.size] = store[rows]  # fancy indexing copies before the write
        self._size = int(count)
        self._pos = int(count) % self.capacity

    def data(self) -> dict[str, np.ndarray]:
        """Copies of every stored transition (in storage order), e.g. to fit a world model.

        Returns:
            ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated`` and ``truncated``
            arrays with ``len(self)`` rows (flags as float32 0/1).
        """
        n = self._size
        return {
            "obs": self._obs[:n].copy(),
            "action": self._action[:n].copy(),
            "reward": self._reward[:n].copy(),
            "next_obs": self._next_obs[:n].copy(),
            "terminated": self._terminated[:n].copy(),
            "truncated": self._truncated[:n].copy(),
        }

    def state_dict(self) -> dict[str, Any]:
        """Counters and shapes as plain data (the arrays are saved by ``save``).

        Returns:
            A JSON-serialisable dict with ``capacity``, ``obs_shape``, ``action_shape``,
            ``pos``, ``size`` and ``total_added``.
        """
        return {
            "capacity": self.capacity,
            "obs_shape": list(self.obs_shape),
            "action_shape": list(self.action_shape),
            "pos": self._pos,
            "size": self._size,
            "total_added": self._total_added,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the stored transitions and counters to an ``.npz`` file, atomically.

        The file is written under a temporary name in the same folder and renamed, so a crash
        mid-write never leaves a truncated buffer at ``path`` (STYLE.md, convention 6).

        Args:
            path: Destination file (conventionally ending in ``.npz``).
        """
        path = Path(path)
        size = self._size
        counters = self.state_dict()
        payload: dict[str, np.ndarray] = {
            "format_version": np.asarray(_FORMAT_VERSION),
            "obs": self._obs[:size],
            "action": self._action[:size],
            "reward": self._reward[:size],
            "next_obs": self._next_obs[:size],
            "terminated": self._terminated[:size].astype(np.bool_),
            "truncated": self._truncated[:size].astype(np.bool_),
            "obs_shape": np.asarray(self.obs_shape, dtype=np.int64),
            "action_shape": np.asarray(self.action_shape, dtype=np.int64),
        }
        for key in ("capacity", "pos", "size", "total_added"):
            payload[key] = np.asarray(counters[key], dtype=np.int64)

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: np.savez appends no ".npz" to it
                np.savez(f, **payload)  # type: ignore[arg-type]

        atomic_write(path, write)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReplayBuffer:
        """Read a buffer written by ``save``.

        Args:
            path: File written by ``save``.

        Returns:
            A buffer with the same capacity, contents, write position and counters.

        Raises:
            ValueError: If the file cannot be read (missing, truncated, damaged, not an
                ``.npz``), is not a buffer of a known format or is inconsistent; the message
                names the file.
        """
        try:
            data = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise ValueError(f"replay buffer {path} does not exist") from None
        except (OSError, EOFError, ValueError, zipfile.BadZipFile) as err:
            raise ValueError(_unreadable(path, err)) from None
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError(f"{path} is not a ReplayBuffer file: a single array, not an .npz")
        try:
            return cls._from_npz(path, data)
        except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:  # read lazily
            raise ValueError(_unreadable(path, err)) from None
        finally:
            data.close()

    @classmethod
    def _from_npz(cls, path: str | os.PathLike[str], data: Any) -> ReplayBuffer:
        """The buffer held by the opened ``.npz`` ``data`` of ``path`` (see :meth:`load`)."""
        counters = ("capacity", "pos", "size", "total_added")
        missing = [k for k in (*_ARRAY_KEYS, *counters) if k not in data]
        if missing:
            raise ValueError(f"{path} is not a ReplayBuffer file: missing {missing}")
        version = int(data["format_version"]) if "format_version" in data else 0
        if version != _FORMAT_VERSION:
            raise ValueError(f"{path}: buffer format_version {version}, expected {_FORMAT_VERSION}")
        buf = cls(
            int(data["capacity"]),
            obs_shape=tuple(int(d) for d in data["obs_shape"]),
            action_shape=tuple(int(d) for d in data["action_shape"]),
        )
        size, pos = int(data["size"]), int(data["pos"])
        if not 0 <= size <= buf.capacity or not 0 <= pos < buf.capacity:
            raise ValueError(
                f"{path}: size={size}, pos={pos} inconsistent with capacity={buf.capacity}"
            )
        for key in _ARRAY_KEYS:
            arr = data[key]
            if arr.shape[0] != size:
                raise ValueError(f"{path}: {key} holds {arr.shape[0]} rows, size is {size}")
            getattr(buf, f"_{key}")[:size] = arr
        buf._size = size
        buf._pos = pos
        total = int(data["total_added"])
        if total < size:
            raise ValueError(f"{path}: total_added={total} is less than size={size}")
        buf._total_added = total
        return buf


def _unreadable(path: str | os.PathLike[str], err: BaseException) -> str:
    """The message for a buffer file that numpy cannot read."""
    reason = read_failure(path, err)
    return f"replay buffer {path} cannot be read: truncated, damaged or not an .npz ({reason})"


def concat_batches(*batches: Batch) -> Batch:
    """One batch from several (e.g. MBPO's real and model shares), in the given order.

    Example:
        >>> b = Batch(*(torch.zeros(2, 1) for _ in range(2)), *(torch.zeros(2) for _ in range(4)))
        >>> concat_batches(b, b).reward.shape
        torch.Size([4])
    """
    if not batches:
        raise ValueError("concat_batches needs at least one batch")
    return Batch(
        obs=torch.cat([b.obs for b in batches]),
        action=torch.cat([b.action for b in batches]),
        reward=torch.cat([b.reward for b in batches]),
        next_obs=torch.cat([b.next_obs for b in batches]),
        terminated=torch.cat([b.terminated for b in batches]),
        truncated=torch.cat([b.truncated for b in batches]),
    )
