"""Allocation problems from a file, for ``tiltalloc allocate FILE``.

A ``.json``, ``.toml`` or ``.npz`` file holds the keys ``B`` and ``nu`` and optionally ``lo``,
``hi``, ``weights``, ``output_weights``, ``epsilon``, ``u_pref``, ``u0``, ``working_set``,
``pin``, ``pin_values`` and ``method`` -- the arguments of :func:`.api.allocate`.  ``nu`` of
shape (m,) is one problem; (N, m) is N problems (:func:`.api.allocate_many`).  In JSON, where
there is no infinity, a bound may be the string ``"inf"`` or ``"-inf"`` (as the toolkit's
JSON writers write it).
"""

from __future__ import annotations

import json
import os
import tomllib
from typing import Any

import numpy as np

from ..errors import ConfigError, shorten
from ..io import json_safe
from ..status import Status
from .api import allocate, allocate_many

__all__ = ["KEYS", "load_problems", "solve_file"]

KEYS = ("B", "nu", "lo", "hi", "weights", "output_weights", "epsilon", "u_pref", "u0",
        "working_set", "pin", "pin_values", "method")
_FORMATS = (".json", ".toml", ".npz")


def _numbers(key: str, value: Any) -> Any:
    """JSON/TOML lists with "inf"/"-inf" strings as floats; anything else as it is."""
    if isinstance(value, list):
        return [_numbers(key, v) for v in value]
    if isinstance(value, str):
        if value in ("inf", "+inf", "-inf"):
            return float(value)
        raise ConfigError(f"{key}: {shorten(value)} is not a number (a bound may be "
                          "\"inf\" or \"-inf\")")
    return value


def load_problems(path: str | os.PathLike) -> dict[str, Any]:
    """The keyword arguments in ``path`` (see the module docstring).

    Raises
    ------
    ConfigError
        For a missing or unreadable file, an unknown format or key, or a missing ``B``/``nu``.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in _FORMATS:
        raise ConfigError(f"cannot read {path}: unknown format {ext or '(none)'}; accepted: "
                          f"{', '.join(_FORMATS)}")
    try:
        if ext == ".npz":
            with np.load(path, allow_pickle=False) as z:
                data: dict[str, Any] = {k: z[k] for k in z.files}
            if "method" in data:
                data["method"] = str(data["method"])
        else:
            with open(path, "rb") as fh:
                raw = fh.read()
            data = (json.loads(raw.decode("utf-8")) if ext == ".json"
                    else tomllib.loads(raw.decode("utf-8")))
    except FileNotFoundError:
        raise ConfigError(f"cannot read {path}: no such file") from None
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        text = getattr(exc, "strerror", None) or str(exc).splitlines()[0]
        raise ConfigError(f"cannot read {path}: {text}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table of keys ({', '.join(KEYS)}), not "
                          f"{type(data).__name__}")
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r}; accepted: {', '.join(KEYS)}")
    for key in ("B", "nu"):
        if key not in data:
            raise ConfigError(f"{path}: missing key {key!r} (the problem needs B and nu)")
    if "method" in data and not isinstance(data["method"], str):
        raise ConfigError(f"{path}: method must be a string, not {shorten(data['method'])}")
    return {k: (v if k == "method" else _numbers(k, v)) for k, v in data.items()}


def solve_file(path: str | os.PathLike, method: str | None = None) -> dict[str, Any]:
    """Solve the problems in ``path``; the JSON-ready result (``method``, ``u``, ``status``,
    ``iterations``, ``working_set``, and ``message`` for one problem).  ``method`` overrides
    the file's (default ``qp``)."""
    kw = load_problems(path)
    file_method = kw.pop("method", None)
    kw["method"] = method or file_method or "qp"
    nu = np.asarray(kw["nu"], dtype=object)
    if nu.ndim >= 2:
        out = allocate_many(kw.pop("B"), kw.pop("nu"), **kw)
        return json_safe({"method": kw["method"], "problems": len(out),
                          "u": out.u, "status": out.status_names,
                          "iterations": out.iterations, "working_set": out.working_set})
    r = allocate(kw.pop("B"), kw.pop("nu"), **kw)
    return json_safe({"method": kw["method"], "problems": 1, "u": r.u,
                      "status": Status(r.status).label, "iterations": r.iterations,
                      "working_set": r.working_set, "message": r.message})
