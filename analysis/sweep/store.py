"""The sweep's Parquet store: the output directory, its metadata, one file per batch.

Every file is written to a hidden temporary name and renamed, so it is whole or absent;
``resume`` reads the ``index`` column of the files present.
"""

from __future__ import annotations

import contextlib
import importlib.metadata as md
import json
import os
import platform
import sys
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import Scenario

from .plan import ROW_METRICS, _columns_of
from .spec import SweepSpec, _as_toml, _field

__all__ = ["prepare_out", "write_part", "schema", "batches"]

def schema(spec: SweepSpec):
    import pyarrow as pa  # deferred: pyarrow, only where rows are written or read

    base = Scenario(json.loads(json.dumps(spec.base)))
    types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(),
             "string": pa.string()}
    cols = [("index", pa.int64()), ("point", pa.int64()), ("allocator", pa.string())]
    for key in [a.key for a in spec.grid] + [a.key for a in spec.random]:
        f = _field(key, base)
        t = {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(),
             "str": pa.string(), "floats": pa.float64()}[f.kind]
        for name, _ in _columns_of(key, base.get(key)):
            cols.append((name, t))
    names = {c for c, _ in cols}
    cols += [(c, types[t]) for c, t in ROW_METRICS if c not in names]
    return pa.schema(cols)



def _versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    try:
        out["tiltalloc"] = md.version("tiltalloc")
    except md.PackageNotFoundError:
        out["tiltalloc"] = str(getattr(sys.modules.get("tiltalloc"), "__version__", "unknown"))
    for pkg in ("numpy", "scipy", "numba", "dask", "distributed", "pyarrow"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def prepare_out(out: Path, spec: SweepSpec, resume: bool) -> np.ndarray:
    """Check/create ``out``; the boolean mask of run indices already written.

    The caller holds ``out``'s lock (:class:`.owner.SweepLock`) around this and the writes.
    Every part file present is read and checked before any run (a whole Parquet file, this
    sweep's columns, indices in range and written once), so a bad one is named here rather
    than found by a traceback midway.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"cannot write the sweep output --out {out}: "
                   f"{exc.strerror or type(exc).__name__}") from None
    done = np.zeros(spec.n_runs, dtype=bool)
    parts = sorted(out.glob("part-*.parquet"))
    meta = out / "_sweep.json"
    want = json.loads(json.dumps(spec.to_dict()))
    if parts:
        if not resume:
            raise ConfigError(f"--out {out} already holds a sweep; pass --resume to finish it or "
                       "choose another directory")
        try:
            have = json.loads(meta.read_text())["spec"]
            if not isinstance(have, dict):
                raise TypeError(have)
        except (OSError, ValueError, KeyError, TypeError):
            raise ConfigError(f"--out {out} has sweep rows but no readable _sweep.json; cannot "
                       "resume") from None
        if have != want:
            diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            raise ConfigError(f"--resume: the spec differs from the one in {out} (in "
                       f"{', '.join(diff)}); use the same spec or another --out")
        names = schema(spec).names
        for p in parts:
            done |= _part_indices(p, names, spec.n_runs, done)
    for tmp in out.glob(".part-*.tmp"):  # a write cut short by a kill
        tmp.unlink()
    (out / "_spec.toml").write_text(spec.text or _as_toml(spec))
    (out / "_sweep.json").write_text(json.dumps(
        {"spec": want, "columns": [f.name for f in schema(spec)]}, indent=1))
    (out / "_versions.json").write_text(json.dumps(_versions(), indent=1))
    return done


def _part_indices(p: Path, names: list[str], n_runs: int, done: np.ndarray) -> np.ndarray:
    """The mask of the indices in part ``p``, or a ConfigError naming what is wrong with it."""
    import pyarrow.parquet as pq  # deferred: pyarrow, only where rows are written or read

    def bad(why: str) -> ConfigError:
        return ConfigError(f"--resume: {p} is not a part of this sweep ({why}); remove it "
                           "and resume again to rerun its rows")

    try:
        have = pq.read_schema(p).names
        idx = pq.read_table(p, columns=["index"]).column(0).to_numpy()
    except Exception as exc:  # pyarrow raises several types for a file that is not Parquet
        raise bad(f"{type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''}"
                  ) from None
    if have != names:
        extra = sorted(set(have) ^ set(names))
        raise bad(f"its columns differ{': ' + ', '.join(extra[:3]) if extra else ' in order'}")
    if idx.size == 0 or idx.min() < 0 or idx.max() >= n_runs:
        raise bad(f"indices outside 0..{n_runs - 1}")
    mask = np.zeros(n_runs, dtype=bool)
    mask[idx] = True
    if int(mask.sum()) != idx.size or (mask & done).any():
        raise bad("a row is written twice")
    return mask



def write_part(out: Path, schema, rows: list[dict[str, Any]]) -> Path:
    import pyarrow as pa  # deferred: pyarrow, only where rows are written or read
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["index"])
    table = pa.Table.from_pylist(rows, schema=schema)
    name = f"part-{rows[0]['index']:09d}-{rows[-1]['index']:09d}.parquet"
    tmp = out / f".{name}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, out / name)
    except BaseException:  # an interrupt in the write, too: no temporary left behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return out / name


def batches(missing: np.ndarray, size: int) -> Iterable[tuple[int, ...]]:
    """Consecutive missing indices, ``size`` at a time (lazily: memory flat)."""
    for s in range(0, missing.size, size):
        yield tuple(int(i) for i in missing[s:s + size])

