"""Analysis of the FL loops: metrics and comparison, linear, saturation and drift analysis.

Submodules (imported on first use, so that ``import tiltalloc.analysis`` stays cheap and one missing
or broken analysis does not take the others down):

- :mod:`tiltalloc.analysis.metrics` -- the numbers of one run and the verdict with its thresholds;
- :mod:`tiltalloc.analysis.compare` -- one scenario with several allocators, in parallel
  (``tiltalloc compare``);
- :mod:`tiltalloc.analysis.sweep` -- grid and Monte Carlo sweeps on Dask, rows to Parquet
  (``tiltalloc sweep``); the engine ``compare`` runs on;
- :mod:`tiltalloc.analysis.studies` -- the studies built from sweeps (gait NNLS vs clipping, drift
  rate, model mismatch, region of convergence);
- :mod:`tiltalloc.analysis.frames` -- the family of relative equilibria and the rotating frame (read
  from the loop's spec), shared by the analyses below;
- :mod:`tiltalloc.analysis.linear` -- the design's poles and margins beside the real loop's;
  :mod:`tiltalloc.analysis.realloop` -- the real loop linearised on the orbit as a
  python-control model, with its margins; :mod:`tiltalloc.analysis.sampled` -- that loop
  sampled, delayed and with motor lag;
- :mod:`tiltalloc.analysis.saturation` -- stability under saturation, composed of
  :mod:`tiltalloc.analysis.satmodel` (the model), :mod:`tiltalloc.analysis.circle` (circle
  criterion), :mod:`tiltalloc.analysis.describing` (describing function),
  :mod:`tiltalloc.analysis.roa` (LMI regions) and :mod:`tiltalloc.analysis.verify` (the full loop's
  check and the certificate statuses);
- :mod:`tiltalloc.analysis.drift` -- state-drift theory on any periodic path
  (``tiltalloc analyze``); :mod:`tiltalloc.analysis.mismatch_drift` -- the drift when the
  plant is not the controller's model.  The theory is in ``docs/theory/``;
- :mod:`tiltalloc.analysis.speed` -- the allocators' speed in the compiled loop, side by side;
- :mod:`tiltalloc.analysis.floquet` -- Floquet stability on any periodic path, planar and 3-D
  (the systems in :mod:`tiltalloc.analysis.floquet_systems`, the margins on the orbit in
  :mod:`tiltalloc.analysis.floquet_margins`, the summary lines in
  :mod:`tiltalloc.analysis.floquet_report`);
- :mod:`tiltalloc.analysis.invertibility` -- where the allocation problem loses rank, over a
  grid of two state coordinates (``analyze --map``).

This package may import :mod:`tiltalloc.alloc`, never :mod:`tiltalloc.reports`.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["metrics", "compare", "sweep", "studies", "frames", "linear", "realloop", "sampled",
           "saturation", "satmodel", "circle", "describing", "roa", "verify", "drift",
           "mismatch_drift", "speed", "floquet", "floquet_systems", "floquet_margins",
           "floquet_report", "floquet_numerics", "invertibility"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
