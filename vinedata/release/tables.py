"""The field tables of the release: pruning weights (by scan or by vine id, in kg, lb or
g) and the per-scan table (scan -> vine, other columns become scan attributes).

Column names are matched flexibly (`COLUMN_ALIASES`, units read from headers such as
`Pruning Weight (lb)` or `pw_kg`), or named with `columns`.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from vinedata.errors import VineError
from vinedata.release.raw import Problem

LB_KG = 0.45359237  # kilograms per international pound
UNITS = {"kg": 1.0, "lb": LB_KG, "g": 1e-3}

COLUMN_ALIASES = {
    "scan": ("scan", "scanid", "scanname", "timestamp", "scantimestamp", "scantime"),
    "vine": ("vineid", "vine", "vineno", "vinenumber", "vinenum", "plant", "plantid"),
    "weight": ("pruningweight", "pruningwt", "pruningmass", "prunedweight", "prunedmass",
               "pw", "weight", "mass"),
}


def _header_name_unit(header: str) -> tuple[str, str | None]:
    """'Pruning Weight (lb)' -> ('pruningweight', 'lb'); 'pw_kg' -> ('pw', 'kg')."""
    h = header.strip().lower()
    unit = None
    m = re.search(r"[\(\[]\s*(kg|kgs|lb|lbs|pounds?|g|grams?)\s*[\)\]]", h)
    if m:
        unit = m[1]
        h = h[:m.start()] + h[m.end():]
    else:
        m = re.search(r"[_\s](kg|lb|lbs|g)$", h)
        if m:
            unit = m[1]
            h = h[:m.start()]
    name = re.sub(r"[^a-z0-9]", "", h)
    if unit is not None:
        unit = {"kgs": "kg", "lbs": "lb", "pound": "lb", "pounds": "lb", "gram": "g",
                "grams": "g"}.get(unit, unit)
    return name, unit


def read_table(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """A CSV (comma, semicolon or tab separated) as header and rows."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise VineError(f"{path}: cannot read table: {e}") from None
    try:
        dialect = csv.Sniffer().sniff(text.splitlines()[0] if text else ",", delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    rows = list(csv.DictReader(text.splitlines(), dialect=dialect))
    header = list(rows[0].keys()) if rows else next(csv.reader(text.splitlines(), dialect), [])
    return [h for h in header if h is not None], rows


def find_columns(header: list[str], mapping: dict[str, str], path: Path) -> dict[str, str]:
    """role (scan, vine, weight) -> header, from the mapping option or the aliases."""
    found: dict[str, str] = {}
    for role, col in mapping.items():
        if role not in COLUMN_ALIASES and role != "unit":
            raise VineError(f"--pruning-columns: unknown role {role!r} (scan, vine, weight)")
        if role != "unit":
            if col not in header:
                raise VineError(f"{path}: no column {col!r} (columns: {', '.join(header)})")
            found[role] = col
    for role, aliases in COLUMN_ALIASES.items():
        if role in found:
            continue
        for alias in aliases:  # aliases in order of preference
            hit = [h for h in header if _header_name_unit(h)[0] == alias
                   and h not in found.values()]
            if hit:
                found[role] = hit[0]
                break
    return found


@dataclass
class PruningTable:
    """Pruning weights (kg) keyed by scan id or vine id, and per-scan metadata."""

    by_scan: dict[str, float] = field(default_factory=dict)
    by_vine: dict[str, float] = field(default_factory=dict)
    scan_attrs: dict[str, dict] = field(default_factory=dict)  # from the scans table
    scan_vine: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def weight(self, scan_id: str) -> float | None:
        if scan_id in self.by_scan:
            return self.by_scan[scan_id]
        vine = self.scan_vine.get(scan_id)
        return self.by_vine.get(vine) if vine is not None else None


def _number(v: str) -> float | None:
    try:
        x = float(str(v).strip())
    except ValueError:
        return None
    return x


def load_pruning(pruning: Path | None, scans_table: Path | None, columns: dict[str, str],
                 unit: str | None, problems: list[Problem]) -> PruningTable:
    """Read the pruning table (by scan or by vine id) and the scan -> vine table."""
    t = PruningTable(source=str(pruning or ""))
    if scans_table is not None:
        header, rows = read_table(scans_table)
        cols = find_columns(header, {}, scans_table)
        if "scan" not in cols:
            raise VineError(f"{scans_table}: no scan column (one of: "
                            f"{', '.join(COLUMN_ALIASES['scan'])})")
        for n, row in enumerate(rows, 2):
            sid = (row.get(cols["scan"]) or "").strip()
            if not sid:
                continue
            attrs = {}
            for k, v in row.items():
                if k is None or k == cols["scan"] or v is None or v == "":
                    continue
                key = re.sub(r"[^A-Za-z0-9_]", "_", k.strip())
                num = _number(v)
                attrs[key] = num if (num is not None and k != cols.get("vine")) else v.strip()
            t.scan_attrs[sid] = attrs
            if "vine" in cols and row.get(cols["vine"]):
                t.scan_vine[sid] = row[cols["vine"]].strip()
    if pruning is None:
        return t
    header, rows = read_table(pruning)
    cols = find_columns(header, columns, pruning)
    if "weight" not in cols:
        raise VineError(f"{pruning}: no pruning-weight column (columns: {', '.join(header)}); "
                        "name it with --pruning-columns weight=COLUMN")
    key_role = "scan" if "scan" in cols else "vine" if "vine" in cols else None
    if key_role is None:
        raise VineError(f"{pruning}: no scan or vine id column (columns: {', '.join(header)}); "
                        "name it with --pruning-columns scan=COLUMN or vine=COLUMN")
    if key_role == "vine" and not t.scan_vine:
        raise VineError(f"{pruning}: weights are per vine, but no scans table maps scans to "
                        f"vines (give --scans-table with scan and vine columns)")
    u = columns.get("unit") or unit or _header_name_unit(cols["weight"])[1]
    if u is None:
        problems.append(Problem(str(pruning), f"column {cols['weight']!r} states no unit; "
                                              "taken as kg (set --pruning-unit)"))
        u = "kg"
    if u not in UNITS:
        raise VineError(f"{pruning}: unit {u!r} not one of {', '.join(UNITS)}")
    target = t.by_scan if key_role == "scan" else t.by_vine
    for n, row in enumerate(rows, 2):
        key = (row.get(cols[key_role]) or "").strip()
        raw = (row.get(cols["weight"]) or "").strip()
        if not key:
            continue
        if raw == "" or raw.lower() in ("na", "nan", "n/a", "-"):
            continue
        w = _number(raw)
        if w is None or not math.isfinite(w) or w < 0:
            problems.append(Problem(f"{pruning}:{n}", f"pruning weight {raw!r} is not a "
                                                      "non-negative number; ignored"))
            continue
        target[key] = w * UNITS[u]
    return t


__all__ = ["LB_KG", "UNITS", "COLUMN_ALIASES", "PruningTable", "load_pruning", "read_table",
           "find_columns"]
