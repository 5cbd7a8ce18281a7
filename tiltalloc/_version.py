"""The distribution's version, in one place: pyproject.toml reads it (setuptools ``dynamic``),
and ``tiltalloc.__version__`` and ``tiltalloc.alloc.__version__`` re-export it."""

__all__ = ["__version__"]

__version__ = "0.2.0"
