"""The experiments by name: ``cmpo experiment NAME``."""

from __future__ import annotations

from cmpo.experiments.base import Experiment
from cmpo.experiments.suite import EXPERIMENT as ALL
from cmpo.experiments.suite import MEMBERS

#: Name → experiment, in claim order, ``all`` last.
EXPERIMENTS: dict[str, Experiment] = {m.name: m for m in (*MEMBERS, ALL)}


def get_experiment(name: str) -> Experiment:
    """The experiment called ``name``, or a clear error listing the names.

    >>> get_experiment("training").claims
    ('C4', 'C5', 'C6', 'C7')
    """
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(
            f"unknown experiment {name!r}: expected one of {', '.join(EXPERIMENTS)}"
        ) from None
