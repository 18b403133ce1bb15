"""Comparison tables of several runs (planners, encoders): Markdown, CSV, JSON and a bar chart.

Every file is written whole beside its final name, then renamed, so a reader never sees half a
table.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> rows = [{"row": "a", "success_rate": 0.5, "note": None}]
    >>> out = Path(tempfile.mkdtemp())
    >>> paths = write_tables(out, "demo", "Demo\\n\\n", [Column("row", "row"), Column("success", "success_rate", "{:.2f}"),
    ...                                              Column("note", "note")], rows)
    >>> print((out / "demo.md").read_text().splitlines()[-1])
    | a | 0.50 | - |
    >>> (out / "demo.csv").read_text().splitlines()[0]
    'row,success_rate,note'
"""
from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

from dinowm_rl.data.atomic import publish, write_json_atomic


@dataclass(frozen=True)
class Column:
    """One Markdown column: its header, the row key it shows and how (``None``/NaN show as ``-``)."""

    header: str
    key: str
    fmt: str = "{}"

    def cell(self, row: dict) -> str:
        value = row.get(self.key)
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "-"
        return self.fmt.format(value)


#: ``eval.visual_only=true``: the planner's success with the cost's proprio term off
VISUAL_ONLY = Column("visual cost only", "visual_only_success_rate", "{:.2f}")


def columns_with_values(rows: list[dict], *columns: Column) -> list[Column]:
    """Those of ``columns`` that some row has a value for (optional measurements, e.g. :data:`VISUAL_ONLY`)."""
    return [c for c in columns if any(r.get(c.key) is not None for r in rows)]


def markdown_table(columns: list[Column], rows: list[dict]) -> str:
    """``| a | b |`` lines with a header and separator, one line per row."""
    lines = ["| " + " | ".join(c.header for c in columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(c.cell(r) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    publish(tmp, path)


def write_tables(out: Path, stem: str, head: str, columns: list[Column], rows: list[dict],
                 csv_keys: list[str] | None = None, meta: dict | None = None) -> dict[str, Path]:
    """``<stem>.md`` (``head`` + the table), ``<stem>.csv`` (``csv_keys``, default the columns'
    keys) and ``<stem>.json`` (``{"rows": rows, **meta}``) in ``out``; returns their paths."""
    out = Path(out)
    paths = {ext: out / f"{stem}.{ext}" for ext in ("md", "csv", "json")}
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=csv_keys or [c.key for c in columns], extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    _write_text(paths["md"], head + markdown_table(columns, rows))
    _write_text(paths["csv"], buf.getvalue())
    write_json_atomic(paths["json"], {"rows": rows, **(meta or {})})
    return paths


def write_bar_chart(path: Path, labels: list[str], values: list[float], title: str, ylabel: str = "success rate",
                    lines: dict[str, float] | None = None) -> Path:
    """PNG: one bar per label (NaN bars left empty), ``lines`` as labelled horizontal references."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(labels) + 2), 3.6))
    heights = [0.0 if v is None or math.isnan(v) else v for v in values]
    bars = ax.bar(range(len(labels)), heights, color="tab:blue")
    for bar, v in zip(bars, values):
        text = "-" if v is None or math.isnan(v) else f"{v:.2f}"
        ax.annotate(text, (bar.get_x() + bar.get_width() / 2, bar.get_height()), ha="center", va="bottom", fontsize=8)
    for (name, y), style in zip((lines or {}).items(), ("--", ":", "-.")):
        if y is not None and not math.isnan(y):
            ax.axhline(y, color="gray", linestyle=style, linewidth=1, label=f"{name} ({y:.2f})")
    if lines:
        ax.legend(fontsize=8, loc="upper left")
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    publish(tmp, path)
    return path
