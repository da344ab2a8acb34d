"""``cmpo tune-pid``: tune the fixed-gain PID baseline (SPEC §5).

Objective: inside the agent's action box, minimise the mean (over joints and over 3
disturbance seeds) ``rmse`` after 5 s, subject to ``saturation_fraction`` after 5 s ≤ 1 % on
every seed. Optimiser: the cross-entropy method in action space (a Gaussian search
distribution refitted to the best candidates each iteration) from several starts, every
population evaluated at once on the numpy-batched vector env. Infeasible candidates rank
behind every feasible one; diverged candidates last.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cmpo.control.gains import action_to_gains, gains_dict
from cmpo.envs.config import TrackingConfig
from cmpo.envs.vector_env import ManipulatorTrackingVectorEnv
from cmpo.evaluation.metrics import TRANSIENT


@dataclass(frozen=True)
class TuneConfig:
    """Settings of the PID tuning.

    Attributes:
        seeds: Disturbance seeds every candidate is evaluated on.
        max_saturation: Largest allowed fraction of steps after 5 s with a clipped torque.
        population: Candidates per iteration.
        elites: Best candidates the search distribution is refitted to.
        iterations: Iterations per start.
        starts: Independent starts (the first at the box centre, the others random).
        init_std: Initial standard deviation of the search distribution (action units).
        min_std: Floor of the standard deviation, so a start keeps searching.
        smoothing: Weight of the new fit in the distribution update.
        seed: Seed of the optimiser's own sampling.
    """

    seeds: tuple[int, ...] = (100, 101, 102)
    max_saturation: float = 0.01
    population: int = 48
    elites: int = 8
    iterations: int = 10
    starts: int = 3
    init_std: float = 0.5
    min_std: float = 0.02
    smoothing: float = 0.8
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.seeds:
            raise ValueError("seeds=(): expected at least one disturbance seed")
        for name in ("population", "elites", "iterations", "starts"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r}: expected an integer >= 1")
        if self.elites > self.population:
            raise ValueError(f"elites={self.elites} > population={self.population}")
        if not 0 <= self.max_saturation <= 1:
            raise ValueError(f"max_saturation={self.max_saturation!r}: expected in [0, 1]")


def score_actions(
    actions: NDArray[np.float64], config: TrackingConfig, seeds: tuple[int, ...]
) -> dict[str, NDArray[Any]]:
    """Run every action row as fixed gains on every seed, all at once.

    Returns per candidate and seed: ``rmse`` ``(B, S, 2)``, ``saturation_after`` ``(B, S)``
    (fraction of steps after 5 s with any joint clipped) and ``diverged`` ``(B, S)``.
    """
    b, n_seeds = len(actions), len(seeds)
    env = ManipulatorTrackingVectorEnv(b * n_seeds, config)
    env.reset(seed=[s for _ in range(b) for s in seeds])
    batch = np.repeat(np.asarray(actions, dtype=np.float64), n_seeds, axis=0)
    n = b * n_seeds
    sq_err, sat, count = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    done, diverged = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    for _ in range(config.episode_steps):
        _, _, terminated, truncated, info = env.step(batch)
        live = ~done
        diverged |= terminated & live
        # Each arm's own clock: the vector env restarts an arm that diverged, so one arm's
        # time is not the others' (arm 0 diverging early once scored every arm at rmse 0).
        measured = live & (info["t"] >= TRANSIENT)
        sq_err += np.where(measured[:, None], info["error"] ** 2, 0.0)
        sat += measured & info["saturated"].any(axis=1)
        count += measured
        done |= terminated | truncated
        if done.all():
            break
    count = np.maximum(count, 1)
    return {
        "rmse": np.sqrt(sq_err / count[:, None]).reshape(b, n_seeds, 2),
        "saturation_after": (sat / count).reshape(b, n_seeds),
        "diverged": diverged.reshape(b, n_seeds),
    }


def check_tuning_duration(config: TrackingConfig) -> None:
    """Refuse an episode with no step after the transient, where nothing would be measured.

    The rule of ``cmpo evaluate`` (:func:`~cmpo.evaluation.metrics.tracking_metrics`): some
    step must end at ``t >= 5 s``. Without one every candidate scored rmse 0 and saturation 0,
    and any gains came out "feasible" with objective 0.
    """
    last = config.episode_steps * config.dt
    if last < TRANSIENT:
        raise ValueError(
            f"duration={config.duration!r}: a run of {last:.2f} s has no samples after the "
            f"{TRANSIENT:g} s transient, where tuning measures rmse and saturation: expected "
            f"a duration of at least {TRANSIENT:g} s"
        )


def objective(scores: dict[str, NDArray[Any]], max_saturation: float) -> NDArray[np.float64]:
    """Mean rmse; +1 plus the excess saturation if infeasible; +inf if any seed diverged."""
    value = scores["rmse"].mean(axis=(1, 2))
    excess = np.maximum(scores["saturation_after"].max(axis=1) - max_saturation, 0.0)
    value = np.where(excess > 0, 1.0 + value + excess, value)
    return np.where(scores["diverged"].any(axis=1), np.inf, value)


def tune_pid(
    config: TrackingConfig,
    tune: TuneConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Tune the six PID gains on ``config``; returns the ``gains.json`` content.

    Raises:
        ValueError: If ``config``'s episode ends before the transient does
            (:func:`check_tuning_duration`).
    """
    check_tuning_duration(config)
    tune = tune or TuneConfig()
    rng = np.random.default_rng(tune.seed)
    best_action, best_value = np.zeros(6), np.inf
    history = []
    for start in range(tune.starts):
        mean = np.zeros(6) if start == 0 else rng.uniform(-0.8, 0.8, size=6)
        std = np.full(6, tune.init_std)
        for it in range(tune.iterations):
            pop = np.clip(mean + std * rng.standard_normal((tune.population, 6)), -1.0, 1.0)
            pop[0] = mean  # the current mean is always scored
            values = objective(score_actions(pop, config, tune.seeds), tune.max_saturation)
            order = np.argsort(values)
            elite = pop[order[: tune.elites]]
            mean = tune.smoothing * elite.mean(axis=0) + (1 - tune.smoothing) * mean
            std = np.maximum(
                tune.smoothing * elite.std(axis=0) + (1 - tune.smoothing) * std, tune.min_std
            )
            if values[order[0]] < best_value:
                best_value, best_action = float(values[order[0]]), pop[order[0]].copy()
            history.append({"start": start, "iteration": it, "best": float(values[order[0]])})
            if progress is not None:
                progress(
                    f"start {start + 1}/{tune.starts} iteration {it + 1}/{tune.iterations}: "
                    f"best {values[order[0]]:.5f} (overall {best_value:.5f})"
                )
    if not np.isfinite(best_value):
        box = ", ".join(
            f"{name} {list(getattr(config.gains, name))}" for name in ("kp", "ki", "kd")
        )
        raise ValueError(
            f"every candidate PID diverged on at least one seed in {tune.starts} start(s) of "
            f"{tune.iterations} iteration(s): no stable gains found in the gain box ({box}). "
            "A lighter arm than basic needs lower gains: lower the box with --gain-ranges.*, "
            "Kd's first, and for a very light arm Kp's and Ki's too, lower bounds included; "
            "or search longer (--iterations, --population)"
        )
    final = score_actions(best_action[None], config, tune.seeds)
    gains = action_to_gains(best_action, config.gains)
    return {
        **gains_dict(gains),
        "objective": best_value,
        "rmse_per_seed": final["rmse"][0].tolist(),
        "saturation_after_5s_per_seed": final["saturation_after"][0].tolist(),
        "feasible": bool(final["saturation_after"][0].max() <= tune.max_saturation),
        "env": config.variant,
        "duration": config.duration,
        "tuning": {"method": "cross-entropy method in action space", **asdict(tune)},
        "history": history,
    }
