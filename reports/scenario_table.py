"""Table 1 of the report: every built-in scenario, its keys and their units.

Generated, not written: the scenarios are the package's registry
(:func:`tiltalloc.alloc.scenario.builtin_scenarios`), the keys and units each loop family's
key table (:func:`tiltalloc.alloc.scenario.loop_keys`, the ``reference.*`` keys of each
reference kind).  A key every scenario that has it leaves at its default is named under the
table instead of filling a row of equal cells.
"""

from __future__ import annotations

import math
from typing import Any

from tiltalloc.alloc.scenario import builtin_scenarios, load_scenario, loop_keys

from . import typeset as T

__all__ = ["unit_text", "value_text", "scenario_rows", "scenario_table"]

_SUP = str.maketrans("0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077"
                     "\u2078\u2079\u207b")
_REF_UNITS = {"radius": "m", "speed": "m/s", "period": "s", "centre": "m"}


def unit_text(unit: str) -> str:
    """A key table's unit in print: ``N s^2`` -> ``N s²``, ``rad/s^2`` -> ``rad/s²``."""
    out, i = [], 0
    while i < len(unit):
        if unit[i] == "^":
            j = i + 1
            while j < len(unit) and (unit[j].isdigit() or unit[j] == "-"):
                j += 1
            out.append(unit[i + 1:j].translate(_SUP))
            i = j
        else:
            out.append(unit[i])
            i += 1
    return "".join(out)


def value_text(v: Any) -> str:
    """One scenario value in print: no Python ``None``/``False``/``inf`` left."""
    if v is None:
        return "model's"  # a plant.* key: the plant uses the controller's model value
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        out = f"{v:.6g}"
        if "e" in out:  # 1e-06 -> 1×10⁻⁶
            m, e = out.split("e")
            out = ("" if m == "1" else m + "×") + "10" + str(int(e)).translate(_SUP)
        return out.replace("-", "\u2212")
    if isinstance(v, (list, tuple)):
        return ", ".join(value_text(x) for x in v)
    return str(v)


def _unit(key: str, table: dict) -> str:
    f = table.get(key)
    if f is not None:
        return f.unit
    part = key.split(".", 1)[-1]
    if key.startswith("reference."):
        return _REF_UNITS.get(part, "m" if part.startswith(("cos_", "sin_")) else "")
    return ""


def scenario_rows() -> tuple[list[str], list[dict[str, Any]], list[str]]:
    """(scenario names, rows, keys at their default everywhere).

    A row: ``name`` (the key), ``unit`` and one printed value per scenario ("" where the
    key is not one of that scenario's loop).
    """
    names = list(builtin_scenarios())
    flats, tables = {}, {}
    for n in names:
        sc = load_scenario(n)
        flats[n], tables[n] = sc.flat(), loop_keys(sc.loop)
    keys: list[str] = []
    for n in names:
        keys += [k for k in flats[n] if k not in keys]
    rows, quiet = [], []
    for k in keys:
        have = [n for n in names if k in flats[n]]
        vals = {n: flats[n][k] for n in have}
        defaults = {value_text(tables[n][k].default) for n in have if k in tables[n]}
        shown = {value_text(v) for v in vals.values()}
        at_default = len(defaults) == 1 and shown == defaults
        if at_default:
            quiet.append(k)
            continue
        unit = next((_unit(k, tables[n]) for n in have if _unit(k, tables[n])), "")
        rows.append({"name": k, "unit": unit_text(unit),
                     **{n: value_text(vals[n]) if n in vals else "" for n in names}})
    return names, rows, quiet


def scenario_table() -> str:
    """Typst markup: Table 1 (landscape) and the note under it."""
    names, rows, quiet = scenario_rows()
    cols = [T.Column("unit", "", "unit", str, align="left")]
    cols += [T.Column(n, "", n, str, align="left") for n in names]
    # tight rows: the table and its note fit one landscape sheet (no sheet of a few rows)
    src, _ = T.table(cols, rows, first="key", font_size="6pt", inset="(x: 3pt, y: 1.4pt)",
                     caption=(
        f"The {len(names)} built-in scenarios (`tiltalloc scenarios --show NAME`) and every key "
        "one of them sets, from the loops' key tables. Blank: not a key of that scenario's "
        "loop; model's: the plant uses the controller's value."), label="scenarios")
    # the note in the table's size: at the note's own, its list of keys ran onto a sheet alone
    return (src + "\n#note[#show raw: set text(size: 6pt)\nAt their default in every "
            "built-in scenario that has them: " + ", ".join(f"`{k}`" for k in quiet) + ".]\n")
