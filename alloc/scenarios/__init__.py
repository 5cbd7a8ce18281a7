"""The built-in scenario files (``*.toml``): the scenario registry.

:func:`names` lists them without loading anything else (no numpy, no kernels), so that
``tiltalloc compare --help`` can name every built-in from this folder rather than from a
hand-written list; :func:`tiltalloc.alloc.scenario.builtin_scenarios` gives their paths.
"""

from __future__ import annotations

from importlib import resources

__all__ = ["names"]


def names() -> list[str]:
    """The built-in scenario names (file stems), sorted."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir()
                  if p.name.endswith(".toml"))
