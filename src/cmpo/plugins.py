"""Loading user code that a config names as ``module:attribute`` (learners, algorithms)."""

from __future__ import annotations

import importlib
import re
from typing import Any

__all__ = ["PATH_PATTERN", "import_object"]

#: ``module.sub:Name.attr``: a dotted module, a colon, a dotted attribute path.
PATH_PATTERN = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def import_object(path: str, where: str, hint: str = "") -> Any:
    """The object ``module:attr`` names, or a ValueError that starts with ``where``.

    A module that is not found, one whose own import fails (any exception: a missing
    dependency, a syntax error) and a missing attribute are told apart; ``hint`` is added to
    the last (e.g. how a class defined in a script is found).

    >>> import_object("cmpo.plugins:import_object", "x") is import_object
    True
    >>> import_object("cmpo.plugins:nope", "x")
    Traceback (most recent call last):
    ValueError: x: cmpo.plugins has no nope
    """
    module_name, _, qualname = path.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        raise ValueError(
            f"{where}: cannot import {module_name!r} ({err}); expected 'module:attribute' of a "
            "module on this Python's path"
        ) from None
    except Exception as err:  # the module was found; importing it failed
        raise ValueError(
            f"{where}: importing {module_name!r} failed ({type(err).__name__}: {err})"
        ) from None
    for part in qualname.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{where}: {module_name} has no {qualname}{hint}")
        obj = getattr(obj, part)
    return obj
