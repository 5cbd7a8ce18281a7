"""The ``floquet`` section of ``tiltalloc analyze``'s summary."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["floquet_lines"]


def _z(z: complex) -> str:
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.10g}"
    return f"{z.real:.6g}{z.imag:+.6g}j"


def floquet_lines(fl: Any) -> list[str]:
    """The section's lines, a blank line and the heading first; an exception is one line."""
    out = ["", "floquet (the closed loop linearised along its periodic orbit)"]
    if isinstance(fl, Exception):
        return out + [f"  {fl}"]
    out.append(f"  {fl.scenario} + {fl.allocator} (loop {fl.loop}), period {fl.period:.6g} s; "
               f"orbit by shooting, residual {fl.shooting_residual:.2g}")
    for lab in ("tracking", "null space"):
        mus = [z for z, lb in zip(fl.multipliers, fl.labels, strict=True) if lb == lab]
        if not mus:
            continue
        mods = [abs(z) for z in mus]
        gm = math.exp(sum(math.log(m) for m in mods) / len(mods))
        out.append(f"  {lab + ' multipliers':<26s} {len(mus)}: |mu| {min(mods):.4g}.."
                   f"{max(mods):.4g} (geometric mean {gm:.6g})")
        if lab == "null space":
            out.append("  " + " " * 26 + " " + ", ".join(_z(z) for z in mus))
    out.append(f"  verdict                    {fl.verdict()}")
    d = fl.drift
    if d["names"]:
        out.append("  null-space drift/period    " + ", ".join(
            f"{n} {v:+.4g} {u} (at {c:.6g})" for n, v, u, c in
            zip(d["names"], d["per_period"], d["units"], d["at_orbit_start"], strict=True))
                   + ("  -> drifts" if fl.drifts else "  -> holds"))
    for note in fl.notes:
        out.append(f"  note                       {note}")
    for line in fl.margins.get("lines", []):
        out.append(f"  {line}")
    return out
