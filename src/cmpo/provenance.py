"""Which code produced a result: cmpo's version and, in a git checkout, its commit.

Written into every run's ``summary.json`` (``"code"``) and shown in the experiment reports, so
that a table says which commit its runs were trained with.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path
from typing import Any

import cmpo


def _git(*args: str) -> str | None:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.cache
def code_version() -> dict[str, Any]:
    """``{"cmpo": version, "commit": sha or None, "modified": bool or None}``.

    ``commit`` is set only when this very file is tracked by the enclosing git repository (an
    editable install from a clone), never for an installed copy that merely sits inside some
    other repository; ``modified`` says whether the package's tracked code (``src/``,
    ``pyproject.toml``) differed from that commit.
    Computed once per process: call it at start-up, while the working tree still holds the
    code the process has loaded.
    """
    version: dict[str, Any] = {"cmpo": cmpo.__version__, "commit": None, "modified": None}
    if _git("ls-files", "--error-unmatch", Path(__file__).name) is None:
        return version
    commit = _git("rev-parse", "HEAD")
    # Only the code: docs, benchmarks and the experiment reports that runs rewrite don't count.
    status = _git(
        "status", "--porcelain", "--untracked-files=no", "--", ":/src", ":/pyproject.toml"
    )
    version["commit"] = commit
    version["modified"] = None if status is None else bool(status)
    return version


def describe(version: dict[str, Any] | None) -> str:
    """A short label of :func:`code_version`'s record.

    ``"a1b2c3d4e5f6"``, ``"a1b2c3d4e5f6+modified"``, ``"cmpo 0.1.0"`` (no git checkout), or
    ``"unrecorded"`` for a run written before versions were recorded.

    >>> describe({"cmpo": "0.1.0", "commit": "a1b2c3d4e5f6a7b8", "modified": True})
    'a1b2c3d4e5f6+modified'
    >>> describe(None)
    'unrecorded'
    """
    if not version:
        return "unrecorded"
    commit = version.get("commit")
    if not commit:
        return f"cmpo {version.get('cmpo', '?')}"
    return str(commit)[:12] + ("+modified" if version.get("modified") else "")
