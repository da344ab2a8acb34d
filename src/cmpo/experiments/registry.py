"""The experiments by name: ``cmpo experiment NAME``."""

from __future__ import annotations

from cmpo.experiments.base import Experiment
from cmpo.experiments.suite import EXPERIMENT as ALL
from cmpo.experiments.suite import MEMBERS

#: Name → experiment, in claim order, ``all`` last.
EXPERIMENTS: dict[str, Experiment] = {m.name: m for m in (*MEMBERS, ALL)}
#: The experiments ``cmpo experiment`` runs; :func:`register_experiment` adds others.
BUILTIN_EXPERIMENTS = frozenset(EXPERIMENTS)


def register_experiment(experiment: Experiment) -> None:
    """Add an own experiment, for :func:`cmpo.experiments.main.run_experiment` to run by name.

    It is not part of ``all``, and the command line's ``cmpo experiment`` lists the built-in
    ones only (run it from Python).

    Raises:
        ValueError: If it is not an :class:`Experiment` or its name is taken.
    """
    if not isinstance(experiment, Experiment):
        raise ValueError(f"{experiment!r} is not a cmpo.experiments.base.Experiment")
    name = getattr(experiment, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{experiment!r} has no name: set the class attribute `name`")
    if name in EXPERIMENTS:
        raise ValueError(
            f"experiment {name!r} exists already: expected a new name, not one of "
            f"{', '.join(EXPERIMENTS)}"
        )
    EXPERIMENTS[name] = experiment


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
