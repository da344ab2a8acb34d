"""``cmpo experiment all``: every claim group at once, sharing the runs they have in common.

The union of the member experiments' plans is run once (CMPO on ``basic`` serves eight of the
eleven claims), then each member writes its own folder and report, and ``REPORT.md`` collects
them. Each member keeps its own default number of seeds (5 for ``training`` and
``ablation``, 3 elsewhere) unless ``--seeds`` sets one for all.
"""

from __future__ import annotations

from cmpo.experiments.ablation import EXPERIMENT as ABLATION
from cmpo.experiments.advanced import EXPERIMENT as ADVANCED
from cmpo.experiments.base import Context, Experiment
from cmpo.experiments.disturbance import EXPERIMENT as DISTURBANCE
from cmpo.experiments.finetune import EXPERIMENT as FINETUNE
from cmpo.experiments.generalization import EXPERIMENT as GENERALIZATION
from cmpo.experiments.report import ClaimResult
from cmpo.experiments.sensitivity import EXPERIMENT as SENSITIVITY
from cmpo.experiments.spec import Budget, Plan
from cmpo.experiments.training import EXPERIMENT as TRAINING

#: The claim groups in claim order.
MEMBERS: tuple[Experiment, ...] = (
    GENERALIZATION,
    FINETUNE,
    TRAINING,
    ADVANCED,
    DISTURBANCE,
    ABLATION,
    SENSITIVITY,
)


class Suite(Experiment):
    """All claim groups (C1–C11)."""

    name = "all"
    claims = tuple(c for m in MEMBERS for c in m.claims)
    default_seeds = 0  # each member's own
    summary = "C1-C11: every experiment above, sharing their common runs"

    def members(self) -> list[Experiment]:
        """Every claim group."""
        return list(MEMBERS)

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """The union of the members' plans (``seeds`` ≤ 0: each member's default)."""
        plan = Plan()
        for member in MEMBERS:
            plan = plan + member.declare(seeds if seeds > 0 else member.default_seeds, budget)
        return plan

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """The suite has no claims of its own: each member analyses its own folder."""
        return []


EXPERIMENT = Suite()
