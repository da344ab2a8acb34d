"""Statistics over seeds: pure functions on plain arrays, each with a hand-checkable example.

Every experiment summarises a metric over its seeds by :func:`summarize` (mean, interquartile
mean and a 95 % percentile-bootstrap confidence interval of the mean), compares two groups by
:func:`bootstrap_diff_ci` or :func:`bootstrap_ratio_ci`, and reduces learning curves (eval
``return`` against env steps) to a common grid (:func:`common_grid`, :func:`interpolate_curves`),
a shaded band (:func:`curve_band`) and the sample-efficiency numbers :func:`area_under_curve`
and :func:`steps_to_threshold`. The bootstrap is seeded: the same samples give the same
interval on every machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Summary",
    "area_under_curve",
    "bootstrap_ci",
    "bootstrap_diff_ci",
    "bootstrap_ratio_ci",
    "bootstrap_statistic_ci",
    "common_grid",
    "curve_band",
    "instability",
    "interpolate_curves",
    "interquartile_mean",
    "settling_time",
    "slope",
    "steps_to_threshold",
    "summarize",
]

#: Bootstrap resamples of every interval (the reported digits do not move beyond this).
N_BOOT = 10_000
#: Confidence level of every interval.
CONFIDENCE = 0.95


def _as_1d(x: ArrayLike, name: str = "samples") -> NDArray[np.float64]:
    arr = np.asarray(x, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"{name}: expected at least one value, got none")
    return arr


def interquartile_mean(x: ArrayLike) -> float:
    """Mean of the middle half of the samples (the IQM of Agarwal et al. 2021).

    ``floor(n/4)`` samples are dropped from each end, as ``scipy.stats.trim_mean(x, 0.25)``
    does; with fewer than 4 samples nothing is dropped.

    >>> interquartile_mean([1, 2, 3, 4, 100])   # drops 1 and 100
    3.0
    >>> interquartile_mean([4, 1, 3, 2, 6, 5, 8, 7])   # drops 1, 2 and 7, 8
    4.5
    >>> interquartile_mean([1, 2, 30])
    11.0
    """
    arr = np.sort(_as_1d(x))
    k = arr.size // 4
    return float(np.mean(arr[k : arr.size - k]))


def _percentile_interval(stats: NDArray[np.float64], confidence: float) -> tuple[float, float]:
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(stats, [alpha, 1.0 - alpha])
    return float(low), float(high)


def _check_confidence(confidence: float, n_boot: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence!r}: expected a level in (0, 1)")
    if n_boot < 1:
        raise ValueError(f"n_boot={n_boot!r}: expected an integer >= 1")


def _resampled_means(
    x: NDArray[np.float64], n_boot: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    return x[idx].mean(axis=1)


def bootstrap_ci(
    x: ArrayLike, confidence: float = CONFIDENCE, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the mean of ``x``.

    Resamples ``x`` with replacement ``n_boot`` times from a generator seeded by ``seed``.

    >>> bootstrap_ci([2.0, 2.0, 2.0])   # no spread, no uncertainty
    (2.0, 2.0)
    >>> low, high = bootstrap_ci([0.0, 1.0])   # resampled means lie in {0, 0.5, 1}
    >>> (low, high)
    (0.0, 1.0)
    >>> low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    >>> 1.0 < low < 3.0 < high < 5.0
    True
    """
    _check_confidence(confidence, n_boot)
    arr = _as_1d(x)
    rng = np.random.default_rng(seed)
    return _percentile_interval(_resampled_means(arr, n_boot, rng), confidence)


def _paired_or_apart(
    arr_a: NDArray[np.float64], arr_b: NDArray[np.float64], n_boot: int, seed: int, paired: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Resampled means of both groups: the same seed indices for both (paired) or apart."""
    rng = np.random.default_rng(seed)
    if not paired:
        return _resampled_means(arr_a, n_boot, rng), _resampled_means(arr_b, n_boot, rng)
    if arr_a.size != arr_b.size:
        raise ValueError(
            f"paired samples need equal sizes, got {arr_a.size} and {arr_b.size}: pair them "
            "by seed first"
        )
    idx = rng.integers(0, arr_a.size, size=(n_boot, arr_a.size))
    return arr_a[idx].mean(axis=1), arr_b[idx].mean(axis=1)


def bootstrap_diff_ci(
    a: ArrayLike,
    b: ArrayLike,
    confidence: float = CONFIDENCE,
    n_boot: int = N_BOOT,
    seed: int = 0,
    paired: bool = False,
) -> tuple[float, float]:
    """Bootstrap confidence interval of ``mean(a) − mean(b)``.

    Each group is resampled apart, or, with ``paired``, both with the same indices: ``a[i]``
    and ``b[i]`` belong together (the same agent and evaluation seed under two conditions),
    so their shared seed-to-seed variation cancels.

    >>> bootstrap_diff_ci([3.0, 3.0], [1.0, 1.0, 1.0])
    (2.0, 2.0)
    >>> low, high = bootstrap_diff_ci([0.0, 1.0], [0.0, 0.0])
    >>> (low, high)
    (0.0, 1.0)
    >>> bootstrap_diff_ci([1.0, 5.0], [0.0, 4.0], paired=True)  # every pair differs by 1
    (1.0, 1.0)
    """
    _check_confidence(confidence, n_boot)
    arr_a, arr_b = _as_1d(a, "a"), _as_1d(b, "b")
    mean_a, mean_b = _paired_or_apart(arr_a, arr_b, n_boot, seed, paired)
    return _percentile_interval(mean_a - mean_b, confidence)


def bootstrap_ratio_ci(
    a: ArrayLike,
    b: ArrayLike,
    confidence: float = CONFIDENCE,
    n_boot: int = N_BOOT,
    seed: int = 0,
    paired: bool = False,
) -> tuple[float, float]:
    """Bootstrap confidence interval of ``mean(a) / mean(b)`` (``b``'s values must be > 0).

    ``paired`` as in :func:`bootstrap_diff_ci`.

    >>> bootstrap_ratio_ci([3.0, 3.0], [2.0, 2.0])
    (1.5, 1.5)
    >>> bootstrap_ratio_ci([1.0, 4.0], [2.0, 8.0], paired=True)  # every pair has ratio 0.5
    (0.5, 0.5)
    """
    _check_confidence(confidence, n_boot)
    arr_a, arr_b = _as_1d(a, "a"), _as_1d(b, "b")
    if np.any(arr_b <= 0):
        raise ValueError(f"b={arr_b.tolist()}: a ratio needs positive denominators")
    mean_a, mean_b = _paired_or_apart(arr_a, arr_b, n_boot, seed, paired)
    return _percentile_interval(mean_a / mean_b, confidence)


def bootstrap_statistic_ci(
    statistic: Callable[[Sequence[NDArray[np.float64]]], float],
    groups: Sequence[ArrayLike],
    confidence: float = CONFIDENCE,
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Bootstrap interval of any statistic of several groups, each resampled on its own.

    ``statistic`` receives the list of resampled groups (in the order given).

    >>> spread = lambda g: float(max(x.mean() for x in g) - min(x.mean() for x in g))
    >>> bootstrap_statistic_ci(spread, [[1.0, 1.0], [4.0, 4.0]])
    (3.0, 3.0)
    """
    _check_confidence(confidence, n_boot)
    arrays = [_as_1d(g, f"group {i}") for i, g in enumerate(groups)]
    rng = np.random.default_rng(seed)
    values = np.empty(n_boot)
    for k in range(n_boot):
        values[k] = statistic([g[rng.integers(0, g.size, g.size)] for g in arrays])
    return _percentile_interval(values, confidence)


@dataclass(frozen=True)
class Summary:
    """A metric over seeds: count, mean, interquartile mean and the mean's bootstrap CI."""

    n: int
    """Number of samples (seeds)."""
    mean: float
    """Arithmetic mean."""
    iqm: float
    """Interquartile mean (:func:`interquartile_mean`)."""
    ci_low: float
    """Lower end of the 95 % bootstrap interval of the mean."""
    ci_high: float
    """Upper end of the 95 % bootstrap interval of the mean."""

    def format(self, scale: float = 1.0, digits: int = 3) -> str:
        """``mean [low, high]`` with ``digits`` significant digits, values × ``scale``.

        >>> summarize([0.0, 1.0]).format()   # resampled means lie in {0, 0.5, 1}
        '0.5 [0, 1]'
        >>> summarize([0.0015, 0.0025]).format(scale=1e3)
        '2 [1.5, 2.5]'
        """

        def g(v: float) -> str:
            return f"{v * scale:.{digits}g}"

        return f"{g(self.mean)} [{g(self.ci_low)}, {g(self.ci_high)}]"


def summarize(x: ArrayLike, seed: int = 0) -> Summary:
    """:class:`Summary` of the samples ``x`` (non-finite values are an error).

    >>> s = summarize([1.0, 2.0, 3.0, 4.0, 10.0])
    >>> (s.n, s.mean, s.iqm)
    (5, 4.0, 3.0)
    >>> s.ci_low < s.mean < s.ci_high
    True
    """
    arr = _as_1d(x)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"summarize: non-finite samples {arr.tolist()}")
    low, high = bootstrap_ci(arr, seed=seed)
    return Summary(arr.size, float(arr.mean()), interquartile_mean(arr), low, high)


def common_grid(xs: Sequence[ArrayLike], num: int | None = None) -> NDArray[np.float64]:
    """Evenly spaced points over the range that every curve covers.

    From the largest first x to the smallest last x, with ``num`` points (default: the
    length of the longest curve).

    >>> common_grid([[0, 10, 20], [5, 15, 25, 35]]).tolist()
    [5.0, 10.0, 15.0, 20.0]
    >>> common_grid([[0, 100]], num=3).tolist()
    [0.0, 50.0, 100.0]
    """
    if not xs:
        raise ValueError("common_grid needs at least one curve")
    arrays = [_as_1d(x, "curve x") for x in xs]
    low = max(float(a.min()) for a in arrays)
    high = min(float(a.max()) for a in arrays)
    if low > high:
        raise ValueError(f"curves share no x range (largest start {low} > smallest end {high})")
    n = num if num is not None else max(a.size for a in arrays)
    return np.linspace(low, high, max(n, 1))


def interpolate_curves(
    curves: Sequence[tuple[ArrayLike, ArrayLike]], grid: ArrayLike
) -> NDArray[np.float64]:
    """Each curve ``(x, y)`` linearly interpolated onto ``grid``: shape ``(n_curves, n_grid)``.

    Outside a curve's range its end values are held (as :func:`numpy.interp` does).

    >>> interpolate_curves([([0, 2], [0, 4]), ([0, 1, 2], [1, 1, 1])], [0, 1, 2]).tolist()
    [[0.0, 2.0, 4.0], [1.0, 1.0, 1.0]]
    """
    g = _as_1d(grid, "grid")
    rows = []
    for x, y in curves:
        xa, ya = _as_1d(x, "curve x"), _as_1d(y, "curve y")
        if xa.shape != ya.shape:
            raise ValueError(f"curve x has {xa.size} points but y has {ya.size}")
        order = np.argsort(xa, kind="stable")
        rows.append(np.interp(g, xa[order], ya[order]))
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), g.size)


def curve_band(
    ys: ArrayLike, confidence: float = CONFIDENCE, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mean and bootstrap CI band, per grid point, of curves ``ys`` of shape ``(n, n_grid)``.

    The same resampled seeds are used at every grid point, so the band is that of the mean
    curve.

    >>> mean, low, high = curve_band([[0.0, 2.0], [2.0, 2.0]])
    >>> mean.tolist(), low.tolist(), high.tolist()
    ([1.0, 2.0], [0.0, 2.0], [2.0, 2.0])
    """
    _check_confidence(confidence, n_boot)
    arr = np.asarray(ys, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ValueError(f"curve_band expects curves of shape (n >= 1, n_grid), got {arr.shape}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, arr.shape[0], size=(n_boot, arr.shape[0]))
    means = arr[idx].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha], axis=0)
    return arr.mean(axis=0), low, high


def area_under_curve(x: ArrayLike, y: ArrayLike) -> float:
    """Normalised area under a learning curve: the trapezoid integral over the x range.

    Divided by the range's length, so it is the curve's mean height, comparable between
    curves sampled on the same schedule; a single point gives its own value.

    >>> area_under_curve([0, 1, 2], [0, 1, 2])
    1.0
    >>> area_under_curve([0, 10, 20], [0, 10, 10])
    7.5
    >>> area_under_curve([5], [3.0])
    3.0
    """
    xa, ya = _as_1d(x, "x"), _as_1d(y, "y")
    if xa.shape != ya.shape:
        raise ValueError(f"x has {xa.size} points but y has {ya.size}")
    order = np.argsort(xa, kind="stable")
    xa, ya = xa[order], ya[order]
    if xa.size == 1 or xa[-1] == xa[0]:
        return float(ya.mean())
    area = float(np.sum((xa[1:] - xa[:-1]) * (ya[1:] + ya[:-1]) / 2.0))
    return area / float(xa[-1] - xa[0])


def score_diverged(returns: ArrayLike, diverged: ArrayLike, worst: float | None) -> np.ndarray:
    """Evaluation returns with each diverged evaluation scored ``worst`` (spec-notes §60).

    A diverged evaluation's own return stops at the divergence; ``worst`` is the lowest return
    the evaluation allows. ``worst=None`` (no known bound, e.g. a Gymnasium env) keeps them.

    >>> score_diverged([500.0, -40.0], [0, 1], -3000.0).tolist()
    [500.0, -3000.0]
    """
    ra = np.asarray(returns, dtype=np.float64)
    if worst is None:
        return ra
    return np.where(np.asarray(diverged, dtype=np.float64) > 0, worst, ra)


def steps_to_threshold(x: ArrayLike, y: ArrayLike, threshold: float) -> float:
    """The first x at which ``y >= threshold`` (``math.inf`` if it never gets there).

    Read at the curve's own points (the evaluation schedule), not interpolated.

    >>> steps_to_threshold([1000, 2000, 3000], [0.2, 0.8, 0.9], 0.75)
    2000.0
    >>> steps_to_threshold([1000, 2000], [0.2, 0.3], 0.75)
    inf
    """
    xa, ya = _as_1d(x, "x"), _as_1d(y, "y")
    order = np.argsort(xa, kind="stable")
    xa, ya = xa[order], ya[order]
    hits = np.flatnonzero(ya >= threshold)
    return float(xa[hits[0]]) if hits.size else math.inf


def instability(y: ArrayLike) -> float:
    """Mean drop between consecutive points of a learning curve (0 for a monotone rise).

    ``sum(max(0, y_k − y_{k+1})) / (n − 1)``: how much the curve gives back on average.

    >>> instability([1.0, 3.0, 2.0, 4.0, 1.0])   # drops of 1 and 3 over 4 steps
    1.0
    >>> instability([1.0, 2.0, 3.0])
    0.0
    """
    ya = _as_1d(y, "y")
    if ya.size < 2:
        return 0.0
    drops = np.maximum(0.0, ya[:-1] - ya[1:])
    return float(drops.sum() / (ya.size - 1))


def slope(x: ArrayLike, y: ArrayLike) -> float:
    """Least-squares slope of ``y`` on ``x`` (a trend; needs two distinct x values).

    >>> slope([0, 1, 2, 3], [1, 3, 5, 7])
    2.0
    >>> slope([0, 1, 2], [0, 1, 0])
    0.0
    """
    xa, ya = _as_1d(x, "x"), _as_1d(y, "y")
    if xa.shape != ya.shape:
        raise ValueError(f"x has {xa.size} points but y has {ya.size}")
    dx = xa - xa.mean()
    denom = float(np.sum(dx * dx))
    if denom == 0.0:
        raise ValueError("slope needs at least two distinct x values")
    return float(np.sum(dx * (ya - ya.mean())) / denom)


def settling_time(t: ArrayLike, error: ArrayLike, band: float) -> float:
    """The time after which every joint's ``|e|`` stays within ``band`` (inf if never).

    ``error`` has shape ``(T,)`` or ``(T, joints)``; the answer is the time of the first row
    from which on all later rows are inside the band.

    >>> settling_time([1, 2, 3, 4], [[0.5, 0.1], [0.2, 0.0], [0.01, 0.02], [0.0, 0.01]], 0.05)
    3.0
    >>> settling_time([1, 2], [0.1, 0.2], 0.05)
    inf
    """
    ta = _as_1d(t, "t")
    e = np.abs(np.asarray(error, dtype=np.float64)).reshape(ta.size, -1)
    outside = np.flatnonzero(np.any(e > band, axis=1))
    if outside.size == 0:
        return float(ta[0])
    last = int(outside[-1])
    return float(ta[last + 1]) if last + 1 < ta.size else math.inf
