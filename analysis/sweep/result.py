"""The result of a sweep: its rows on disk, their counts and quantiles, and its plot."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltalloc.alloc.io import json_safe

from .. import metrics as M
from .plot import plot_sweep
from .spec import SweepSpec

__all__ = ["Sweep"]

_QUANTILE_METRICS = ("final_error", "rms_error", "ise", "final_split", "min_omega",
                     "time_at_limit")


@dataclass
class Sweep:
    """A finished (or interrupted) sweep: its directory, spec and summary numbers.

    The rows stay on disk; :meth:`rows` reads them (all, or some columns).
    """

    path: Path
    spec: SweepSpec
    n_runs: int
    n_written: int
    new_runs: int
    where: str
    wall_time: float
    batch_size: int
    failed_batches: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def complete(self) -> bool:
        return self.n_written == self.n_runs

    def rows(self, columns: Sequence[str] | None = None):
        """The rows as a ``pyarrow.Table`` sorted by ``index``."""
        import pyarrow.parquet as pq  # deferred: pyarrow, only where rows are written or read

        t = pq.read_table(self.path, columns=list(columns) if columns else None)
        if "index" in t.column_names:
            t = t.sort_by("index")
        return t

    def column(self, name: str) -> np.ndarray:
        return self.rows(["index", name]).column(name).to_numpy(zero_copy_only=False)

    def verdict_counts(self) -> dict[str, dict[str, int]]:
        """Verdict counts per allocator (counted by Arrow, not row by row)."""
        t = self.rows(["allocator", "verdict"]).group_by(["allocator", "verdict"]).aggregate(
            [([], "count_all")])
        out: dict[str, dict[str, int]] = {n: {} for n in self.spec.allocators}
        for a, v, c in zip(t.column("allocator").to_pylist(), t.column("verdict").to_pylist(),
                           t.column("count_all").to_pylist(), strict=True):
            out[a][v] = int(c)
        return out

    def quantiles(self, qs: Sequence[float] = (0.05, 0.25, 0.5, 0.75, 0.95)
                  ) -> dict[str, dict[str, list[float]]]:
        """Per allocator and metric: quantiles of the finite values (one column at a time)."""
        import pyarrow.compute as pc  # deferred: pyarrow, only where rows are written or read
        import pyarrow.parquet as pq

        out: dict[str, dict[str, list[float]]] = {n: {} for n in self.spec.allocators}
        for metric in _QUANTILE_METRICS:
            t = pq.read_table(self.path, columns=["allocator", metric])
            for n in self.spec.allocators:
                col = t.filter(pc.equal(t.column("allocator"), n)).column(metric)
                x = col.to_numpy(zero_copy_only=False).astype(float)
                x = x[np.isfinite(x)]
                out[n][metric] = ([float(v) for v in np.quantile(x, qs)] if x.size
                                  else [math.nan] * len(qs))
        return out

    def summary(self) -> str:
        """Verdict counts per allocator and metric quantiles, as text."""
        lines = [f"sweep {self.path}: {self.n_written} of {self.n_runs} runs written "
                 f"({self.new_runs} new, on {self.where}, batches of {self.batch_size}, "
                 f"{self.wall_time:.1f} s)"]
        if self.n_written == 0:
            return "\n".join(lines + ["interrupted: nothing written yet"] * self.interrupted)
        counts = self.verdict_counts()
        vs = list(M.VERDICTS) + ["failed"]
        wn = max(9, *(len(n) for n in counts))
        # one space at least between two columns: "unrecovered" is 11 characters
        cw = [max(10, len(v) + 1) for v in vs]
        lines.append("verdicts:".ljust(wn + 2) + "".join(f"{v:>{w}}" for v, w in zip(
            vs, cw, strict=True)))
        for n, c in counts.items():
            lines.append(f"  {n:<{wn}}" + "".join(f"{c.get(v, 0):>{w}}" for v, w in zip(
                vs, cw, strict=True)))
        qs = self.quantiles()
        lines.append("quantiles (5 %, 25 %, 50 %, 75 %, 95 %) of the finite values:")
        for n, per in qs.items():
            for metric, q in per.items():
                lines.append(f"  {n:<{wn}} {metric:<14}" + "".join(
                    f" {v:>10.3g}" for v in q))
        if self.failed_batches:
            lines.append(f"{len(self.failed_batches)} batch(es) failed for good: "
                         f"{self.failed_batches[0]}; run again with --resume")
        if self.interrupted:
            lines.append("interrupted: the rows written are kept; --resume finishes the sweep")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return json_safe({"path": str(self.path), "spec": self.spec.to_dict() | {"base": None},
                          "n_runs": self.n_runs, "n_written": self.n_written,
                          "verdicts": self.verdict_counts() if self.n_written else {},
                          "quantiles": self.quantiles() if self.n_written else {},
                          "failed_batches": self.failed_batches,
                          "interrupted": self.interrupted})

    def plot(self, metric: str = "final_error", fig=None):
        """The metric against the grid, one panel per allocator on shared scales, with
        units and a title (:func:`.plot.plot_sweep`): a heat map over a 2-D grid, a line
        with the runs and their spread over a 1-D grid, distributions without a grid."""
        return plot_sweep(self, metric, fig)
