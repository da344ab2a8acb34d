"""Classical controllers on every variant: SPEC §4's metrics over 3 disturbance seeds.

``.venv/bin/python benchmarks/tracking_table.py`` prints a markdown table (mean ± std over seeds;
errors in mrad, rmse and max|e| after 5 s).
"""

from __future__ import annotations

import argparse

import numpy as np

from cmpo.control.fixed_pid import FixedGainPID
from cmpo.control.sliding_mode import SlidingModeConfig, SlidingModeController
from cmpo.envs.presets import VARIANTS
from cmpo.evaluation.evaluate import evaluation_config
from cmpo.evaluation.metrics import tracking_metrics
from cmpo.evaluation.rollout import Controller, rollout


def controllers() -> dict[str, Controller]:
    """The tuned PID and sliding mode at four model errors."""
    out: dict[str, Controller] = {"PID (tuned on basic)": FixedGainPID()}
    for eps in (0.0, 0.1, 0.2, 0.4):
        out[f"SMC ε={eps}"] = SlidingModeController(SlidingModeConfig(model_error=eps))
    return out


def fmt(values: np.ndarray, scale: float = 1.0, digits: int = 2) -> str:
    """``mean ± std`` over seeds (axis 0), per joint when 2-D."""
    v = np.asarray(values) * scale
    mean, std = v.mean(axis=0), v.std(axis=0)
    if v.ndim == 1:
        return f"{mean:.{digits}f} ± {std:.{digits}f}"
    return " / ".join(f"{m:.{digits}f}±{s:.{digits}f}" for m, s in zip(mean, std, strict=True))


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    print(
        "| variant | controller | rmse₁/rmse₂ [mrad] | max\\|e\\|₁/₂ [mrad] | IAE₁/₂ [rad·s] "
        "| input cost₁/₂ [N²m²] | input fluct.₁/₂ [N·m] | saturated [%] | return | diverged |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for variant in VARIANTS:
        config = evaluation_config(variant)
        for name, controller in controllers().items():
            runs = []
            diverged = 0
            for seed in args.seeds:
                r = rollout(controller, config, seed)
                diverged += r.diverged
                runs.append(
                    tracking_metrics(r.t, r.error, r.torque, r.saturated, r.reward, config.dt)
                )
            m = {k: np.array([run[k] for run in runs]) for k in runs[0]}
            print(
                f"| {variant} | {name} | {fmt(m['rmse'], 1e3)} | {fmt(m['max_abs_error'], 1e3)} "
                f"| {fmt(m['iae'], 1, 3)} | {fmt(m['input_cost'], 1, 0)} "
                f"| {fmt(m['input_fluctuation'])} | {fmt(m['saturation_fraction'], 100, 1)} "
                f"| {fmt(m['return'], 1, 1)} | {diverged}/{len(args.seeds)} |"
            )


if __name__ == "__main__":
    main()
