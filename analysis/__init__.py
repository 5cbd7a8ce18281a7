"""Analysis of the FL loops: metrics and comparison, linear, saturation and drift analysis.

Submodules (imported on first use, so that ``import analysis`` stays cheap and one missing
or broken analysis does not take the others down):

- :mod:`analysis.metrics` -- the numbers of one run and the verdict with its thresholds;
- :mod:`analysis.compare` -- one scenario with several allocators, in parallel
  (``tiltalloc compare``);
- :mod:`analysis.sweep` -- grid and Monte Carlo sweeps on Dask, rows to Parquet
  (``tiltalloc sweep``); the engine ``compare`` runs on;
- :mod:`analysis.studies` -- the studies built from sweeps (gait NNLS vs clipping, drift
  rate, model mismatch, region of convergence);
- :mod:`analysis.linear`, :mod:`analysis.saturation`, :mod:`analysis.drift` -- poles and
  margins, saturation stability, state-drift theory (``tiltalloc analyze``).

This package may import :mod:`alloc`, never :mod:`reports`.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["metrics", "compare", "sweep", "studies", "linear", "saturation", "drift"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
