"""Convert the wls-alloc regression set (1000 cases, 4 objectives x 6 inputs) to ``cases.npz``.

Usage::

    python tests/data/wls_alloc/convert.py SOURCE [--out tests/data/wls_alloc/cases.npz]

``SOURCE`` is either a git directory of ``noidvan/wls-alloc`` (bare or not; the files are read
with ``git show <rev>:tests/regression/...``, ``--rev`` defaults to ``HEAD``) or a folder that
holds ``c_test_cases.rs`` and ``c_ref.rs`` (e.g. a checkout's ``tests/regression``).

The upstream files list every number with 11 significant digits, which round-trips float32
exactly, so the arrays are stored as float32, the precision the C harness ran in.

Layout of ``cases.npz`` (N = 1000):

- ``G`` (N, 4, 6): effectiveness. Upstream's ``jg`` is nalgebra column-major storage,
  ``[[f32; 4]; 6]`` = six columns of four rows, hence the transpose below.
- ``wv`` (N, 4), ``wu`` (N, 6): output and input weights as given (W_u not yet normalised);
- ``v`` (N, 4): virtual command; ``lb``, ``ub``, ``u0``, ``up`` (N, 6): bounds, initial guess,
  preferred input;
- ``us_case`` (N, 6): the ``us`` field of ``c_test_cases.rs`` (the solution stored with the
  C test cases);
- ``c_ref_us`` (N, 6), ``c_ref_exit`` (N,), ``c_ref_iter`` (N,): ``c_ref.rs``, the C
  QR_NAIVE solver's output, exit code and iteration count (cold start from ``u0``);
- ``source_commit``: the upstream commit the files came from (or ``"files"``).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

__all__ = ["parse_cases", "parse_refs", "main"]

CASE_FIELDS = {"jg": 24, "wv": 4, "wu": 6, "v": 4, "lb": 6, "ub": 6, "u0": 6, "up": 6, "us": 6}
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _blocks(text: str, struct: str) -> list[str]:
    """The bodies of every ``struct { ... }`` literal in the static array of ``text``."""
    start = text.index("= [", text.index("pub static"))
    body = text[start:]
    out = []
    for m in re.finditer(rf"\b{struct}\s*\{{", body):
        depth, i = 1, m.end()
        while depth:
            depth += {"{": 1, "}": -1}.get(body[i], 0)
            i += 1
        out.append(body[m.end() : i - 1])
    return out


def _fields(block: str) -> dict[str, list[float]]:
    """Map each field name of one struct literal to its numbers, in source order."""
    out: dict[str, list[float]] = {}
    for name, arr in re.findall(r"(\w+)\s*:\s*(\[(?:[^\[\]]|\[[^\[\]]*\])*\])", block):
        out[name] = [float(x) for x in re.findall(_NUM, arr)]
    for name, val in re.findall(r"(\w+)\s*:\s*(\d+)\s*,?\s*(?=\w+\s*:|$)", block):
        out[name] = [float(val)]
    return out


def parse_cases(text: str) -> dict[str, np.ndarray]:
    """Parse ``c_test_cases.rs`` into float32 arrays (see the module docstring)."""
    n_declared = int(re.search(r"N_CASES:\s*usize\s*=\s*(\d+)", text).group(1))
    rows = [_fields(b) for b in _blocks(text, "TestCase")]
    if len(rows) != n_declared:
        raise ValueError(f"found {len(rows)} TestCase literals, N_CASES says {n_declared}")
    out = {}
    for name, size in CASE_FIELDS.items():
        vals = [r[name] for r in rows]
        if any(len(x) != size for x in vals):
            raise ValueError(f"field {name!r}: expected {size} numbers in every case")
        out[name] = np.array(vals, dtype=np.float32)
    # jg is [[f32; 4]; 6]: six columns of four rows (nalgebra ArrayStorage is column-major).
    out["G"] = out.pop("jg").reshape(-1, 6, 4).transpose(0, 2, 1).copy()
    out["us_case"] = out.pop("us")
    return out


def parse_refs(text: str) -> dict[str, np.ndarray]:
    """Parse ``c_ref.rs``: the C QR_NAIVE solution, exit code and iteration count per case."""
    rows = [_fields(b) for b in _blocks(text, "CRef")]
    for r in rows:
        if len(r.get("us", [])) != 6 or "exit_code" not in r or "iter" not in r:
            raise ValueError("a CRef literal lacks us[6], exit_code or iter")
    return {
        "c_ref_us": np.array([r["us"] for r in rows], dtype=np.float32),
        "c_ref_exit": np.array([r["exit_code"][0] for r in rows], dtype=np.int8),
        "c_ref_iter": np.array([r["iter"][0] for r in rows], dtype=np.int16),
    }


def _read(source: Path, rev: str) -> tuple[str, str, str]:
    """Texts of c_test_cases.rs and c_ref.rs, and the commit they came from."""
    if (source / "c_test_cases.rs").is_file():
        return ((source / "c_test_cases.rs").read_text(), (source / "c_ref.rs").read_text(),
                "files")

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(source), *args], check=True,
                              capture_output=True, text=True).stdout

    commit = git("rev-parse", rev).strip()
    return (git("show", f"{commit}:tests/regression/c_test_cases.rs"),
            git("show", f"{commit}:tests/regression/c_ref.rs"), commit)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", type=Path, help="wls-alloc git dir, or a folder with the .rs files")
    p.add_argument("--rev", default="HEAD", help="git revision to read (default HEAD)")
    p.add_argument("--out", type=Path, default=Path(__file__).with_name("cases.npz"))
    a = p.parse_args(argv)
    cases_rs, ref_rs, commit = _read(a.source, a.rev)
    data = parse_cases(cases_rs)
    refs = parse_refs(ref_rs)
    if len(refs["c_ref_us"]) != len(data["G"]):
        print(f"convert: {len(refs['c_ref_us'])} CRef vs {len(data['G'])} cases", file=sys.stderr)
        return 2
    np.savez_compressed(a.out, **data, **refs, source_commit=np.array(commit))
    print(f"wrote {a.out}: {len(data['G'])} cases from {commit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
