"""Constant-gain landscape on ``basic``: where in the action box good gains lie.

For constant actions (fixed gains) on the 30 s evaluation task (disturbance seed 10 000, the
engine's periodic-evaluation seed) it prints the eval rmse (joint mean, after 5 s) and the mean
SPEC §3 reward per step:
- along the Kp/Ki action axes from the tuned gains (Kd fixed at the tuned values),
- along the Kd axes (Kp/Ki at the tuned values),
- the box centre and 20 random constant actions,
- Kp and Ki scaled beyond SPEC's box (a box 10× wider upwards, Kd fixed).

``.venv/bin/python benchmarks/gain_landscape.py`` writes ``benchmarks/results/gain_landscape.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import GainRanges, gains_to_action
from cmpo.envs.config import TrackingConfig
from cmpo.evaluation.rollout import rollout

SEED = 10_000


class Constant:
    """A controller that always returns one action."""

    name, mode = "constant", "gains"

    def __init__(self, action: np.ndarray) -> None:
        self.action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)

    def reset(self) -> None:
        """Memoryless."""

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        """The constant action."""
        return self.action


def score(action: np.ndarray, config: TrackingConfig) -> tuple[float, float, bool]:
    """Joint-mean rmse after 5 s [mrad], mean reward per step, diverged."""
    record = rollout(Constant(action), config, SEED)
    after = record.t > 5.0
    rmse = float(np.sqrt((record.error[after] ** 2).mean(axis=0)).mean()) if after.any() else np.nan
    return 1e3 * rmse, float(record.reward.mean()), record.diverged


def main() -> None:
    """Print and write the landscape tables."""
    start = time.perf_counter()
    box = GainRanges()
    config = TrackingConfig(variant="basic", duration=30.0)
    tuned = gains_to_action(default_gains(), box)
    lines = [
        "# Constant-gain landscape on basic",
        "",
        "Command: `.venv/bin/python benchmarks/gain_landscape.py`; 30 s, disturbance seed "
        f"{SEED}; rmse = joint mean after 5 s.",
        "",
        f"Tuned action (Kp1, Kp2, Ki1, Ki2, Kd1, Kd2): {np.round(tuned, 3).tolist()}",
        "",
        "| constant action | rmse [mrad] | mean reward / step | diverged |",
        "|---|---:|---:|:---:|",
    ]

    def row(label: str, action: np.ndarray, cfg: TrackingConfig = config) -> None:
        rmse, reward, diverged = score(action, cfg)
        lines.append(f"| {label} | {rmse:.2f} | {reward:.4f} | {'yes' if diverged else ''} |")

    for value in (1.0, 0.999, 0.995, 0.99, 0.98, 0.95, 0.9, 0.7, 0.5, 0.0, -0.5):
        action = tuned.copy()
        action[:4] = value
        where = f" (tanh of {np.arctanh(value):.2f})" if 0 < value < 1 else ""
        row(f"Kp, Ki axes at {value:+.3g}{where}, Kd tuned", action)
    for value in (-1.0, -0.5, 0.0, 0.5, 1.0):
        action = tuned.copy()
        action[4:] = value
        row(f"Kd axes at {value:+.2f}, Kp, Ki tuned", action)
    row("box centre (all 0)", np.zeros(6))
    rng = np.random.default_rng(0)
    randoms = sorted(score(rng.uniform(-1, 1, 6), config)[0] for _ in range(20))
    lines += [
        "",
        "20 random constant actions, rmse [mrad] sorted: " + ", ".join(f"{r:.0f}" for r in randoms),
        "",
        "Beyond SPEC's box (Kp and Ki upper bounds × 10, Kd tuned):",
        "",
        "| Kp × | Ki × | rmse [mrad] | mean reward / step | diverged |",
        "|---:|---:|---:|---:|:---:|",
    ]
    wide = GainRanges(
        kp=((10.0, 30000.0), (5.0, 15000.0)), ki=((1.0, 30000.0), (1.0, 15000.0)), kd=box.kd
    )
    wide_config = config.replace(gains=wide)
    base = default_gains()
    for kp in (1.0, 1.5, 2.0, 4.0):
        for ki in (1.0, 4.0):
            gains = base * np.array([kp, kp, ki, ki, 1.0, 1.0])
            rmse, reward, diverged = score(gains_to_action(gains, wide), wide_config)
            lines.append(
                f"| {kp:g} | {ki:g} | {rmse:.2f} | {reward:.4f} | {'yes' if diverged else ''} |"
            )
    lines += ["", f"({time.perf_counter() - start:.0f} s)"]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(__file__).parent / "results" / "gain_landscape.md"
    out.write_text(text)


if __name__ == "__main__":
    main()
