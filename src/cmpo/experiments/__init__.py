"""The paper's claims (SPEC §8) as experiments: ``cmpo experiment NAME``.

One module per claim group, each declaring its runs and analysing their folders:
:mod:`~cmpo.experiments.generalization` (C1, C2), :mod:`~cmpo.experiments.finetune` (C3),
:mod:`~cmpo.experiments.training` (C4–C7), :mod:`~cmpo.experiments.advanced` (C8),
:mod:`~cmpo.experiments.disturbance` (C9), :mod:`~cmpo.experiments.ablation` (C10),
:mod:`~cmpo.experiments.sensitivity` (C11), and :mod:`~cmpo.experiments.suite` (``all``).
The machinery they share: :mod:`~cmpo.experiments.spec` (run declarations and folders),
:mod:`~cmpo.experiments.runner` (the local backend, resume logic),
:mod:`~cmpo.experiments.ray_backend` (Ray Tune), :mod:`~cmpo.experiments.stats`,
:mod:`~cmpo.experiments.figures` and :mod:`~cmpo.experiments.report`.

>>> from cmpo.experiments import EXPERIMENTS
>>> " ".join(EXPERIMENTS)
'generalization finetune training advanced disturbance ablation sensitivity all'
"""

from cmpo.experiments.main import ExperimentResult, run_experiment
from cmpo.experiments.registry import EXPERIMENTS, get_experiment
from cmpo.experiments.spec import Budget, EvalSpec, Layout, Plan, RunSpec

__all__ = [
    "EXPERIMENTS",
    "Budget",
    "EvalSpec",
    "ExperimentResult",
    "Layout",
    "Plan",
    "RunSpec",
    "get_experiment",
    "run_experiment",
]
