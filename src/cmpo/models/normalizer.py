"""Float64 z-scoring of world-model inputs (SPEC.md section 6).

The statistics live in float64 buffers: the arm's inputs mix angles of order 1 with velocities
and gains whose spread differs by orders of magnitude, and a float32 mean of 10^5 rows loses the
digits that the small dimensions need. Only the result is cast to float32, the networks' dtype.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

__all__ = ["Normalizer"]

# SPEC.md section 6: a dimension whose spread is below this is constant in the data (for example
# a gain the agent never changed); dividing by its std would blow rounding noise up to O(1).
_MIN_STD = 1e-12


class Normalizer(nn.Module):
    """Per-dimension z-scoring ``(x - mean) / std`` with float64 statistics.

    It is an ``nn.Module`` holding two buffers, so that a model that owns one carries its
    statistics in its own ``state_dict`` (tensors only) and through ``.to(device)``. Before
    ``fit`` it is the identity (mean 0, std 1).

    Args:
        dim: Number of input dimensions.

    Example:
        >>> norm = Normalizer(2)
        >>> norm.fit(np.array([[0.0, 5.0], [2.0, 5.0]]))
        >>> norm.normalize(torch.tensor([[1.0, 5.0], [3.0, 6.0]]))
        tensor([[0., 0.],
                [2., 1.]])
    """

    mean: Tensor
    std: Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"Normalizer.dim={dim!r}; accepted: an int >= 1")
        self.dim = dim
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("std", torch.ones(dim, dtype=torch.float64))

    def fit(self, x: np.ndarray) -> None:
        """Set mean and std (population, ``ddof=0``) from data; a std below 1e-12 becomes 1.

        Args:
            x: Data of shape ``[N, dim]``, ``N >= 1``, finite.

        Raises:
            ValueError: If the shape is wrong, the array is empty or holds non-finite values.
        """
        data = np.asarray(x, dtype=np.float64)
        if data.ndim != 2 or data.shape[1] != self.dim or data.shape[0] == 0:
            raise ValueError(f"Normalizer.fit expects shape [N >= 1, {self.dim}], got {data.shape}")
        if not np.all(np.isfinite(data)):
            raise ValueError("Normalizer.fit got non-finite values")
        mean = data.mean(axis=0)
        std = data.std(axis=0)
        std = np.where(std < _MIN_STD, 1.0, std)
        with torch.no_grad():
            self.mean.copy_(torch.from_numpy(mean))
            self.std.copy_(torch.from_numpy(std))

    def normalize(self, x: Tensor) -> Tensor:
        """Return ``(x - mean) / std``, computed in float64 and cast to float32.

        Args:
            x: Tensor whose last axis has ``dim`` entries.

        Returns:
            The z-scored tensor, float32, same shape.
        """
        return ((x.to(torch.float64) - self.mean) / self.std).to(torch.float32)

    def denormalize(self, x: Tensor) -> Tensor:
        """Invert ``normalize``: ``x * std + mean``, computed in float64 and cast to float32.

        Args:
            x: Z-scored tensor whose last axis has ``dim`` entries.

        Returns:
            The tensor in the original units, float32, same shape.
        """
        return (x.to(torch.float64) * self.std + self.mean).to(torch.float32)
