"""One logger for every algorithm: ``record(key, value)`` then ``dump(env_steps)``.

Keys live in fixed namespaces, and each namespace is one CSV in the run folder (the CSVs are
what figures read): ``train/`` → ``metrics.csv`` (one row per training episode), ``eval/`` →
``eval.csv`` (one row per evaluation), any other namespace ``ns/`` → ``ns.csv`` (``model/``,
``curiosity/`` …). Every row starts with ``env_steps``. The same scalars go to a TensorBoard
event file under ``tb/``.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from cmpo.engine.tensorboard import EventWriter
from cmpo.io import atomic_write_text

CSV_FILES = {"train": "metrics.csv", "eval": "eval.csv"}


def csv_name(namespace: str) -> str:
    """File name of a namespace's CSV."""
    return CSV_FILES.get(namespace, f"{namespace}.csv")


def _fmt(value: float) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    return repr(float(value)) if math.isfinite(value) else str(float(value))


class Logger:
    """Buffered scalar logging to per-namespace CSVs and TensorBoard.

    Nothing in the folder changes before the first :meth:`dump`: a resume that is refused after
    the logger was made (a checkpoint part that does not load, another curiosity learner)
    leaves the CSVs as they were and adds no TensorBoard file.

    Args:
        folder: The run folder.
        tensorboard: Also write TensorBoard events under ``folder/tb``.
    """

    def __init__(self, folder: str | Path, tensorboard: bool = True) -> None:
        self.folder = Path(folder)
        self._pending: dict[str, dict[str, float]] = {}
        self._headers: dict[str, list[str]] = {}
        self._rows: dict[str, int] = {}
        for namespace in self._existing_namespaces():
            header, rows = self._read(namespace)
            self._headers[namespace] = header
            self._rows[namespace] = len(rows)
        self._tensorboard = tensorboard
        self._tb: EventWriter | None = None
        # Rows each CSV is cut back to before the first write (set by truncate).
        self._cut: dict[str, int] | None = None

    def record(self, key: str, value: float) -> None:
        """Remember ``value`` for ``key`` (``namespace/name``) until the next :meth:`dump`."""
        namespace, sep, name = key.partition("/")
        if not sep or not name or namespace == "" or "/" in name:
            raise ValueError(f"log key {key!r}: expected 'namespace/name', e.g. 'train/return'")
        self._pending.setdefault(namespace, {})[name] = value

    def dump(self, env_steps: int) -> None:
        """Write one row per namespace recorded since the last dump."""
        self._apply_cut()
        scalars: dict[str, float] = {}
        for namespace, values in self._pending.items():
            header = self._headers.get(namespace)
            if not header:  # no file yet, or an empty one
                header = ["env_steps", *values]
                self._headers[namespace] = header
                self._append(namespace, ",".join(header) + "\n")
            extra = [k for k in values if k not in header]
            if extra:
                header = self._widen(namespace, extra)
            row = [str(env_steps)] + [_fmt(values[k]) if k in values else "" for k in header[1:]]
            self._append(namespace, ",".join(row) + "\n")
            self._rows[namespace] = self._rows.get(namespace, 0) + 1
            scalars.update({f"{namespace}/{k}": float(v) for k, v in values.items()})
        self._pending.clear()
        if self._tensorboard and scalars:
            if self._tb is None:
                self._tb = EventWriter(self.folder / "tb")
            self._tb.add_scalars(env_steps, scalars)

    def rows(self) -> dict[str, int]:
        """Data rows written so far per namespace (stored in checkpoints)."""
        return dict(self._rows)

    def truncate(self, rows: dict[str, int]) -> None:
        """Cut every CSV back to ``rows`` data rows (resuming from a checkpoint).

        The files are checked now and cut at the first :meth:`dump`, so that
        a resume refused before it writes anything leaves them untouched. A CSV the checkpoint
        counts rows of must exist: a resume without it would lose those rows for good.
        """
        existing = self._existing_namespaces()
        lost = [
            f"{csv_name(ns)} ({keep})" for ns, keep in rows.items() if keep and ns not in existing
        ]
        if lost:
            raise ValueError(
                f"the run folder {str(self.folder)!r} lacks {', '.join(lost)}: the checkpoint "
                "counts that many rows of each; restore the files, or delete the run folder to "
                "train the run again"
            )
        for namespace in existing:
            keep = rows.get(namespace, 0)
            if self._rows[namespace] < keep:
                raise ValueError(
                    f"{csv_name(namespace)} has {self._rows[namespace]} rows but the checkpoint "
                    f"expects {keep}: the run folder is inconsistent"
                )
        self._cut = {namespace: rows.get(namespace, 0) for namespace in existing}
        for namespace, keep in self._cut.items():
            self._rows[namespace] = keep
            if keep == 0:
                self._headers.pop(namespace, None)
                self._rows.pop(namespace, None)

    def _apply_cut(self) -> None:
        """Cut the CSVs as :meth:`truncate` asked (once, before anything is written)."""
        cut, self._cut = self._cut, None
        for namespace, keep in (cut or {}).items():
            if keep == 0:
                (self.folder / csv_name(namespace)).unlink()
                continue
            header, data = self._read(namespace)
            buf = io.StringIO()
            writer = csv.writer(buf, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(data[:keep])
            atomic_write_text(self.folder / csv_name(namespace), buf.getvalue())

    def close(self) -> None:
        """Close the TensorBoard file."""
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    def _append(self, namespace: str, line: str) -> None:
        with open(self.folder / csv_name(namespace), "a") as f:
            f.write(line)

    def _widen(self, namespace: str, extra: list[str]) -> list[str]:
        """Append columns to a CSV's header; the rows so far get empty cells.

        This happens when a run is resumed by a version that logs more, or when a key is
        first recorded after the namespace's first row. The file is rewritten atomically.
        """
        header, data = self._read(namespace)
        header = header + extra
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(row + [""] * len(extra) for row in data)
        atomic_write_text(self.folder / csv_name(namespace), buf.getvalue())
        self._headers[namespace] = header
        return header

    def _existing_namespaces(self) -> list[str]:
        out = []
        for path in sorted(self.folder.glob("*.csv")):
            inverse = {v: k for k, v in CSV_FILES.items()}
            out.append(inverse.get(path.name, path.stem))
        return out

    def _read(self, namespace: str) -> tuple[list[str], list[list[str]]]:
        text = (self.folder / csv_name(namespace)).read_text()
        lines = text.splitlines(keepends=True)
        if lines and not lines[-1].endswith("\n"):
            lines = lines[:-1]  # a row cut by a kill: not written
        rows = list(csv.reader(lines))
        if not rows:
            return [], []
        return rows[0], rows[1:]
