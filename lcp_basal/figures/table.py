"""Key-number tables written beside each figure (CSV for machines, Markdown for readers).

A :class:`KeyTable` is a titled list of :class:`Row` objects, each a measured ``model`` value
(simulated) next to an optional ``reference`` value (analytic, closed form or expected) with the
relative difference between them. Rows have a stable ``key`` so that tests and notebooks can
look values up (``table["t_d"].model``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Row", "KeyTable"]

CSV_COLUMNS = ("key", "quantity", "model", "reference", "rel_diff", "unit", "note")


@dataclass(frozen=True)
class Row:
    """One key number.

    Parameters
    ----------
    key : str
        Stable identifier (no spaces), e.g. ``"t_d"``.
    quantity : str
        What it is, for a reader (e.g. ``"start of detrainment t_d"``).
    model : float
        The value measured on the simulation.
    reference : float or None
        What it is compared with (analytic solution, closed form, expected limit), or ``None``.
    unit : str
        Unit of both values (``"s"``, ``"-"``, ...).
    note : str
        Where the reference comes from, or how the model value was measured.
    """

    key: str
    quantity: str
    model: float
    reference: float | None = None
    unit: str = "-"
    note: str = ""

    @property
    def rel_diff(self) -> float | None:
        """``model / reference - 1`` (``None`` without a reference; absolute if it is 0)."""
        if self.reference is None:
            return None
        if self.reference == 0.0:
            return self.model - self.reference
        return self.model / self.reference - 1.0


def _fmt(x: float | None, digits: int = 5) -> str:
    if x is None:
        return ""
    if not math.isfinite(x):
        return str(x)
    if x == 0.0:
        return "0"
    if 1e-3 <= abs(x) < 1e5:
        return f"{x:.{digits}g}"
    return f"{x:.{digits - 1}e}"


def _fmt_rel(x: float | None) -> str:
    if x is None:
        return ""
    return f"{100.0 * x:+.3g} %"


@dataclass(frozen=True)
class KeyTable:
    """A titled table of key numbers for one figure."""

    title: str
    rows: tuple[Row, ...]

    def __getitem__(self, key: str) -> Row:
        for row in self.rows:
            if row.key == key:
                return row
        raise KeyError(f"no row {key!r} in table {self.title!r}; rows: "
                       f"{[r.key for r in self.rows]}")

    def keys(self) -> list[str]:
        return [r.key for r in self.rows]

    def to_markdown(self) -> str:
        """A Markdown table (title as a heading line)."""
        lines = [f"**{self.title}**", "",
                 "| quantity | model | reference | model/ref − 1 | unit | note |",
                 "|---|---:|---:|---:|---|---|"]
        for r in self.rows:
            cells = (r.quantity, _fmt(r.model), _fmt(r.reference), _fmt_rel(r.rel_diff), r.unit,
                     r.note)
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        return "\n".join(lines) + "\n"

    def __str__(self) -> str:
        return self.to_markdown()

    def to_csv(self, path: str | Path) -> Path:
        """Write the rows with columns :data:`CSV_COLUMNS` (full precision)."""
        path = Path(path)
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for r in self.rows:
                rel = r.rel_diff
                w.writerow([r.key, r.quantity, repr(float(r.model)),
                            "" if r.reference is None else repr(float(r.reference)),
                            "" if rel is None else repr(float(rel)), r.unit, r.note])
        return path

    def write(self, stem: str | Path) -> tuple[Path, Path]:
        """Write ``<stem>.csv`` and ``<stem>.md``; return both paths."""
        stem = Path(stem)
        md = stem.with_suffix(".md")
        md.write_text(self.to_markdown(), encoding="utf-8")
        return self.to_csv(stem.with_suffix(".csv")), md
