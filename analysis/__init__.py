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
- :mod:`analysis.frames` -- the family of relative equilibria and the rotating frame (read
  from the loop's spec), shared by the analyses below;
- :mod:`analysis.linear` -- the design's poles and margins, and the real loop linearised on
  the orbit as a python-control model with its margins; :mod:`analysis.sampled` -- that loop
  sampled, delayed and with motor lag;
- :mod:`analysis.saturation` -- stability under saturation, composed of
  :mod:`analysis.satmodel` (the model), :mod:`analysis.circle` (circle criterion),
  :mod:`analysis.describing` (describing function), :mod:`analysis.roa` (LMI regions) and
  :mod:`analysis.verify` (the full loop's check and the certificate statuses);
- :mod:`analysis.drift` -- state-drift theory on any periodic path (``tiltalloc analyze``).

This package may import :mod:`alloc`, never :mod:`reports`.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["metrics", "compare", "sweep", "studies", "frames", "linear", "sampled",
           "saturation", "satmodel", "circle", "describing", "roa", "verify", "drift"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
