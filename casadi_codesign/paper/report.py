"""The report writer: numbers as text, markdown tables, CSV files, and ``report.md`` with ``results.json``.

Every file goes into the report's output folder through the package's atomic writes
(:mod:`casadi_codesign.files`), so an interrupted run leaves no half-written file.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..files import atomic_write_bytes, write_json_atomic

__all__ = ["Report", "fmt", "log", "md_table", "pm", "write_csv"]


def fmt(v, digits=4):
    """A table cell: ``N/A`` for ``None``, numbers to ``digits`` significant figures, other values as text."""
    if v is None:
        return "N/A"
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(v)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def pm(value, se, digits=3, unit=""):
    """``value ± se`` (``(noise-free)`` when the standard error is 0, the value alone when it is unknown)."""
    if value is None:
        return "N/A"
    text = f"{value:.{digits}g}{unit}"
    if se == 0:
        text += " (noise-free)"
    elif se is not None:
        text += f" ± {se:.2g}{unit}"
    return text


def md_table(header, rows):
    """A markdown table (``|`` inside a cell becomes ``/``)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(c).replace("|", "/") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_csv(path: Path, header, rows) -> None:
    """A CSV file written atomically (cells with a comma quoted, ``None`` empty)."""

    def cell(c):
        text = "" if c is None else str(c)
        return f'"{text}"' if "," in text else text

    text = ",".join(header) + "\n" + "\n".join(",".join(cell(c) for c in r) for r in rows) + "\n"
    atomic_write_bytes(path, text.encode())


class Report:
    """The report under construction: markdown parts in order, CSV tables written as they come, JSON data."""

    def __init__(self, out: Path):
        self.out = out
        self.parts: list[str] = []
        self.data: dict = {}

    def section(self, title, text=""):
        self.parts.append(f"\n## {title}\n\n{text}".rstrip() + "\n")

    def text(self, text):
        self.parts.append(text.rstrip() + "\n")

    def table(self, name, header, rows, caption=""):
        """The table in the report and in ``<name>.csv``."""
        write_csv(self.out / f"{name}.csv", header, rows)
        self.parts.append((f"{caption}\n\n" if caption else "") + md_table(header, rows) + f"\n\n(`{name}.csv`)\n")

    def figure(self, name, caption):
        self.parts.append(f"![{caption}]({name})\n\n*{caption}*\n")

    def write(self, header, findings_md):
        """``report.md`` (header, findings, then the sections) and ``results.json``."""
        atomic_write_bytes(self.out / "report.md", (header + findings_md + "\n".join(self.parts)).encode())
        write_json_atomic(self.out / "results.json", self.data)


def log(msg):
    """A progress line with the time of day."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)
