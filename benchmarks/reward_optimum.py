"""What tracking does SPEC §3's reward ask for? Reward-maximising gain schedules on ``basic``.

Issue 5's target (and the paper's claim C1) is a learned gain schedule whose eval rmse is at
most the tuned PID's. An RL agent maximises the reward, not the rmse. This script searches,
by the cross-entropy method, for the schedule with the highest mean reward per step on the
30 s evaluation task within three families an agent's policy can represent or approximate,
and reports the rmse (joint mean after 5 s) that the reward's optimum tracks with:

- ``constant``: one gain set for the whole run (6 numbers, the action box's coordinates);
- ``switched``: gain set A until a time T, then B (13 numbers; T is not clipped: T ≤ 0 is
  the constant B);
- ``error-scheduled``: ``a = clip(b + W·g)``, ``g`` the four ``log10(|x| + 1e-4) + 4`` of the
  tracking errors ``e₁, e₂, ė₁, ė₂`` computed from the observation (30 numbers): gains set by
  how far off the arm is, the state feedback a policy network sees.

Each family starts from the tuned PID (its best member at zero curiosity, so to speak) and,
separately, from the box centre. Candidates are scored on the optimisation seeds (the
evaluation's disturbance seed 10 000 and 10 001, the same for every candidate) with the vector
env; the final schedules are re-scored with ``cmpo.evaluation.rollout`` on seed 10 000 (the
engine's periodic evaluation) and on 5 held-out seeds.

``taskset -c 0 .venv/bin/python benchmarks/reward_optimum.py`` writes
``benchmarks/results/reward_optimum.md``.

Options beyond the reward's shape (``--sigma``, ``--varsigma``, ``--tail``) and the box
(``--box-scale``): ``--objective rmse`` searches on the evaluation's metric itself instead of the
reward; ``--search-start trajectory`` scores the search's candidates from ``q(0) = q_d(0)``;
``--save F.json`` keeps every schedule found (all its parameters), ``--init F.json`` searches
from saved schedules and ``--rescore F.json …`` only scores saved schedules under the reward
given. Every table also has each schedule's reward from the trajectory start (no transient).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import GainRanges, gains_to_action
from cmpo.envs.config import TrackingConfig
from cmpo.envs.vector_env import ManipulatorTrackingVectorEnv
from cmpo.evaluation.rollout import rollout

EVAL_SEED = 10_000
SEARCH_SEEDS = (10_000, 10_001)
HELD_OUT_SEEDS = (20_000, 20_001, 20_002, 20_003, 20_004)
DIVERGED_RMSE = 1e4  # mrad: what a diverged candidate scores under ``--objective rmse``


def error_features(obs: np.ndarray) -> np.ndarray:
    """``log10(|x| + 1e-4) + 4`` of ``e₁, e₂, ė₁, ė₂`` from observations ``[N, 8]`` → ``[N, 4]``."""
    e = obs[:, 2:4] - obs[:, 0:2]
    de = obs[:, 6:8] - obs[:, 4:6]
    return np.log10(np.abs(np.concatenate([e, de], axis=1)) + 1e-4) + 4.0


@dataclass(frozen=True)
class Family:
    """A parameterised gain schedule: ``actions(theta [P, D], obs [P, 8], t) → [P, 6]``."""

    name: str
    dim: int
    actions: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
    start: Callable[[np.ndarray], np.ndarray]  # a constant action → the family's parameters
    scale: np.ndarray  # initial CEM standard deviation per parameter


def _constant(theta: np.ndarray, obs: np.ndarray, t: float) -> np.ndarray:
    return np.clip(theta, -1.0, 1.0)


def _switched(theta: np.ndarray, obs: np.ndarray, t: float) -> np.ndarray:
    before = t < theta[:, 12:13]
    return np.clip(np.where(before, theta[:, :6], theta[:, 6:12]), -1.0, 1.0)


def _scheduled(theta: np.ndarray, obs: np.ndarray, t: float) -> np.ndarray:
    g = error_features(obs)  # [P, 4]
    w = theta[:, 6:].reshape(-1, 6, 4)
    return np.clip(theta[:, :6] + np.einsum("pij,pj->pi", w, g), -1.0, 1.0)


FAMILIES = {
    "constant": Family("constant", 6, _constant, lambda a: a.copy(), np.full(6, 0.3)),
    "switched": Family(
        "switched",
        13,
        _switched,
        lambda a: np.concatenate([a, a, [5.0]]),
        np.concatenate([np.full(12, 0.3), [3.0]]),
    ),
    "error-scheduled": Family(
        "error-scheduled",
        30,
        _scheduled,
        lambda a: np.concatenate([a, np.zeros(24)]),
        np.concatenate([np.full(6, 0.3), np.full(24, 0.1)]),
    ),
}


def search_scores(
    family: Family,
    theta: np.ndarray,
    config: TrackingConfig,
    seeds: tuple[int, ...],
    objective: str = "reward",
) -> np.ndarray:
    """Each candidate's score over ``seeds`` (vector env), to be maximised.

    ``objective="reward"``: the mean reward per step. ``"rmse"``: minus the joint-mean rmse
    after 5 s in mrad (the evaluation's metric; a diverged run scores ``DIVERGED_RMSE``).
    """
    p, k = theta.shape[0], len(seeds)
    env = ManipulatorTrackingVectorEnv(p * k, config)
    obs, _ = env.reset(seed=[s for _ in range(p) for s in seeds])
    rep = np.repeat(theta, k, axis=0)
    total = np.zeros(p * k)
    squared = np.zeros((p * k, 2))
    counted = 0
    alive = np.ones(p * k, dtype=bool)
    steps = config.episode_steps
    for i in range(steps):
        obs, reward, terminated, _, info = env.step(family.actions(rep, obs, i * config.dt))
        total += np.where(alive, reward, 0.0)
        if (i + 1) * config.dt > 5.0:
            squared += np.where(alive[:, None], info["error"] ** 2, 0.0)
            counted += 1
        dead = alive & terminated
        # a diverged arm's remaining steps score the reward's lower bound (SPEC §1)
        total[dead] += config.reward_lower_bound * (steps - i - 1)
        alive &= ~terminated
    if objective == "rmse":
        rmse = 1e3 * np.sqrt(squared / max(counted, 1)).mean(axis=1)
        rmse[~alive] = DIVERGED_RMSE
        return -rmse.reshape(p, k).mean(axis=1)
    return (total / steps).reshape(p, k).mean(axis=1)


def cem(
    family: Family,
    mean: np.ndarray,
    config: TrackingConfig,
    rng: np.random.Generator,
    population: int,
    elites: int,
    iterations: int,
    objective: str = "reward",
) -> tuple[np.ndarray, float, list[float]]:
    """Cross-entropy maximisation of :func:`search_scores`; returns the best parameters seen."""
    std = family.scale.copy()
    best, best_score, history = mean.copy(), -np.inf, []
    for _ in range(iterations):
        theta = mean + std * rng.standard_normal((population, family.dim))
        theta[0] = best  # keep the incumbent: the best score never falls
        scores = search_scores(family, theta, config, SEARCH_SEEDS, objective)
        order = np.argsort(scores)[::-1]
        if scores[order[0]] > best_score:
            best, best_score = theta[order[0]].copy(), float(scores[order[0]])
        top = theta[order[:elites]]
        mean, std = top.mean(axis=0), 0.8 * std + 0.2 * top.std(axis=0) + 1e-3
        history.append(best_score)
    return best, best_score, history


class Schedule:
    """One member of a family as a controller for ``cmpo.evaluation.rollout``."""

    name, mode = "schedule", "gains"

    def __init__(self, family: Family, theta: np.ndarray) -> None:
        self.family, self.theta = family, theta[None, :]

    def reset(self) -> None:
        """Memoryless."""

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        """The schedule's gains for this observation and time."""
        row = np.asarray(obs, dtype=np.float64)[None, :]
        return self.family.actions(self.theta, row, t)[0].astype(np.float32)


def score(family: Family, theta: np.ndarray, config: TrackingConfig, seed: int) -> tuple:
    """Joint-mean rmse after 5 s [mrad], mean reward per step, diverged (single env)."""
    record = rollout(Schedule(family, theta), config, seed)
    after = record.t > 5.0
    rmse = float(np.sqrt((record.error[after] ** 2).mean(axis=0)).mean()) if after.any() else np.nan
    return 1e3 * rmse, float(record.reward.mean()), record.diverged


def row(name: str, label: str, family: Family, theta: np.ndarray, config: TrackingConfig) -> str:
    """One table row: seed 10 000, the held-out mean, the reward from the trajectory start."""
    rmse, reward, diverged = score(family, theta, config, EVAL_SEED)
    held = [score(family, theta, config, s) for s in HELD_OUT_SEEDS]
    steady = score(family, theta, config.started_on_trajectory(), EVAL_SEED)[1]
    shown = np.array2string(theta[:13], precision=2, max_line_width=10_000)
    return (
        f"| {name} | {label} | {reward:.5f} | {rmse:.2f} | "
        f"{np.mean([h[1] for h in held]):.5f} | {np.mean([h[0] for h in held]):.2f} | "
        f"{steady:.5f} | {'yes' if diverged or any(h[2] for h in held) else 'no'} | {shown} |"
    )


def main() -> None:
    """Search every family from both starts (or re-score saved schedules) and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--population", type=int, default=48)
    parser.add_argument("--elites", type=int, default=6)
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sigma", type=float, default=0.35, help="σ of Eq. 27 (SPEC: 0.35)")
    parser.add_argument("--varsigma", type=float, default=2.0, help="ς of Eq. 27 (SPEC: 2)")
    parser.add_argument(
        "--tail", type=float, default=0.0, help="reward tail weight (--task.reward-tail; SPEC: 0)"
    )
    parser.add_argument(
        "--box-scale", type=float, default=1.0, help="Kp's and Ki's upper bounds × this (SPEC: 1)"
    )
    parser.add_argument(
        "--objective",
        choices=("reward", "rmse"),
        default="reward",
        help="what the search maximises: the mean reward per step, or minus the rmse after 5 s",
    )
    parser.add_argument(
        "--search-start",
        choices=("spec", "trajectory"),
        default="spec",
        help="where the search's episodes start (the scores in the table: SPEC's start)",
    )
    parser.add_argument(
        "--save", type=Path, help="write every schedule found (full parameters) to this JSON"
    )
    parser.add_argument(
        "--rescore",
        type=Path,
        nargs="+",
        help="no search: score the schedules of these --save files under this reward",
    )
    parser.add_argument(
        "--init",
        type=Path,
        help="search from the schedules of this --save file (of the chosen families) instead of "
        "from the tuned PID and the box centre",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/reward_optimum.md"))
    args = parser.parse_args()
    start = time.perf_counter()
    spec = GainRanges()
    box = GainRanges(
        kp=tuple((lo, hi * args.box_scale) for lo, hi in spec.kp),  # type: ignore[arg-type]
        ki=tuple((lo, hi * args.box_scale) for lo, hi in spec.ki),  # type: ignore[arg-type]
        kd=spec.kd,
    )
    config = TrackingConfig(
        variant="basic",
        duration=30.0,
        sigma=args.sigma,
        varsigma=args.varsigma,
        reward_tail=args.tail,
        gains=box,
    )
    search_config = config.started_on_trajectory() if args.search_start == "trajectory" else config
    tuned = gains_to_action(default_gains(), box).astype(np.float64)
    starts = {"tuned PID": tuned, "box centre": np.zeros(6)}
    const = FAMILIES["constant"]
    goal = "the mean reward per step" if args.objective == "reward" else "minus the rmse after 5 s"
    what = (
        f"re-scored schedules of {' '.join(map(str, args.rescore))}"
        if args.rescore
        else f"search maximising {goal} over the seeds {SEARCH_SEEDS}, episodes from "
        f"{args.search_start}'s start"
    )
    lines = [
        "# Reward-maximising gain schedules on basic"
        if args.objective == "reward" or args.rescore
        else "# rmse-minimising gain schedules on basic",
        "",
        f"Command: `benchmarks/reward_optimum.py {' '.join(sys.argv[1:])}`. Reward: Eq. 27 with "
        f"σ = {args.sigma}, ς = {args.varsigma}, tail {args.tail}; {what}. Scores from SPEC's "
        f"start on the 30 s evaluation task; rmse = joint mean after 5 s. Seed {EVAL_SEED} is "
        f"the engine's periodic evaluation; held-out: seeds {HELD_OUT_SEEDS[0]}–"
        f"{HELD_OUT_SEEDS[-1]} (mean); the trajectory-start reward is seed {EVAL_SEED}'s from "
        "q(0) = q_d(0) (`--task.train-start trajectory`: no start-up transient).",
        "",
        "| schedule | start | mean reward / step (seed 10 000) | rmse [mrad] (seed 10 000) "
        "| held-out reward | held-out rmse [mrad] | reward / step from the trajectory start "
        "| diverged | parameters (the first 13; beyond ±1 acts as ±1) |",
        "|---|---|---:|---:|---:|---:|---:|:---:|---|",
        row("tuned PID (constant)", "—", const, tuned, config),
    ]
    found: list[dict[str, object]] = []
    if args.rescore:
        for path in args.rescore:
            for item in json.loads(path.read_text()):
                theta = np.asarray(item["theta"], dtype=np.float64)
                family = FAMILIES[str(item["family"])]
                label = f"{item['start']} ({path.name})"
                lines.append(row(family.name, label, family, theta, config))
    rng = np.random.default_rng(args.seed)
    saved = json.loads(args.init.read_text()) if args.init else []
    for name in [] if args.rescore else args.families:
        family = FAMILIES[name]
        initial = (
            {
                f"{item['start']} ({args.init.name})": np.asarray(item["theta"], dtype=np.float64)
                for item in saved
                if item["family"] == name
            }
            if args.init
            else {label: family.start(action) for label, action in starts.items()}
        )
        for label, theta0 in initial.items():
            t0 = time.perf_counter()
            theta, _, history = cem(
                family, theta0, search_config, rng, args.population, args.elites,
                args.iterations, args.objective,
            )  # fmt: skip
            lines.append(row(name, label, family, theta, config))
            found.append({"family": name, "start": label, "theta": theta.tolist()})
            shown = [round(h, 5) for h in history[:: max(1, len(history) // 6)]]
            print(
                f"{name} from {label}: {lines[-1]} ({time.perf_counter() - t0:.0f} s; search "
                f"best by iteration {shown})",
                flush=True,
            )
    lines += ["", f"Total {time.perf_counter() - start:.0f} s."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        args.save.write_text(json.dumps(found, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
