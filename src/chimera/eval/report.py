"""A run's report: ``report.md`` with PNG plots beside it, and a self-contained ``report.html``.

Both files carry the same content, built once as a list of blocks: headline tables from a
metrics dict, one trajectory figure per evaluated trajectory (top view against the ground truth
plus error over time) and a per-stage timing chart. The Markdown links the PNGs so it renders
on any forge; the HTML embeds them (base64) so it can be mailed or archived as one file.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chimera.eval.plots import plot_timing, plot_trajectory_errors
from chimera.eval.trajectory_metrics import TrajectoryErrors
from chimera.io.atomic import atomic_write_text

STAT_COLUMNS = ("rmse", "mean", "median", "max", "pairs")


@dataclass(frozen=True)
class _Table:
    header: list[str]
    rows: list[list[str]]


@dataclass(frozen=True)
class _Image:
    path: Path
    caption: str


_Block = tuple[str, list["_Table | _Image | str"]]  # a section: title and its content


@dataclass(frozen=True)
class ReportFiles:
    markdown: Path
    html: Path
    images: list[Path]


@dataclass(frozen=True)
class Figures:
    """The report's PNGs, drawn apart from the tables (:func:`render_figures`): a run draws
    them while it still computes the map metrics the tables show."""

    trajectories: list[_Image]  # one per (name, result), in order
    timing: _Image | None


def render_figures(
    out_dir: str | Path,
    trajectories: Sequence[tuple[str, TrajectoryErrors]] = (),
    timing: Mapping[str, float] | None = None,
) -> Figures:
    """Draw the trajectory figures and the timing chart of :func:`write_report` into
    ``out_dir``."""
    out_dir = Path(out_dir)
    images = []
    for name, r in trajectories:
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        png = plot_trajectory_errors(r, out_dir / f"{r.kind}_{slug}.png", f"{name}: {r.kind}")
        images.append(_Image(png, f"{name}: {r.kind.upper()} (ground truth vs estimate)"))
    chart = None
    if timing:
        chart = _Image(plot_timing(timing, out_dir / "timing.png"), "time per stage")
    return Figures(images, chart)


def write_report(
    out_dir: str | Path,
    metrics: Mapping[str, Any],
    trajectories: Sequence[tuple[str, TrajectoryErrors]] = (),
    timing: Mapping[str, float] | None = None,
    title: str = "Chimera run report",
    info: Mapping[str, Any] | None = None,
    figures: Figures | None = None,
) -> ReportFiles:
    """Write ``report.md``, ``report.html`` and their PNGs into ``out_dir``.

    ``metrics``: section name → flat or nested dict of numbers/strings (e.g.
    ``{"map": MapMetrics.summary()}``); ``trajectories``: (name, ATE or RPE result) pairs to
    tabulate and plot, e.g. ``[("vio", ate_vio), ("vio", rpe_vio), ("pgo", ate_pgo)]``;
    ``timing``: stage → seconds; ``info``: run facts shown first (dataset, duration, version);
    ``figures``: the PNGs of these trajectories and timing, drawn already by
    :func:`render_figures` (None: drawn here).
    """
    out_dir = Path(out_dir)
    if figures is None:
        figures = render_figures(out_dir, trajectories, timing)
    images: list[Path] = []
    sections: list[_Block] = []
    if info:
        sections.append(
            ("Run", [_Table(["item", "value"], [[k, _fmt(v)] for k, v in info.items()])])
        )
    if trajectories:
        table = _Table(
            ["trajectory", "metric", "align", *STAT_COLUMNS],
            [
                [name, r.kind.upper(), r.align, *(_fmt(r.summary()[c]) for c in STAT_COLUMNS)]
                for name, r in trajectories
            ],
        )
        content: list[_Table | _Image | str] = [table, *figures.trajectories]
        images += [im.path for im in figures.trajectories]
        sections.append(("Trajectories", content))
    for name, values in metrics.items():
        if isinstance(values, Mapping):
            rows = [[k, _fmt(v)] for k, v in _flatten(values)]
            sections.append((f"Metrics: {name}", [_Table(["metric", "value"], rows)]))
        else:
            sections.append((f"Metrics: {name}", [_fmt(values)]))
    if timing:
        total = sum(float(s) for s in timing.values())
        rows = [
            [k, f"{float(s):.3f}", f"{100 * float(s) / total:.1f} %" if total else "–"]
            for k, s in timing.items()
        ]
        block: list[_Table | _Image | str] = [_Table(["stage", "seconds", "share"], rows)]
        if figures.timing is not None:
            images.append(figures.timing.path)
            block.append(figures.timing)
        sections.append(("Timing", block))
    md = out_dir / "report.md"
    page = out_dir / "report.html"
    atomic_write_text(md, _markdown(title, sections, out_dir))
    atomic_write_text(page, _html(title, sections))
    return ReportFiles(md, page, images)


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out += _flatten(v, f"{key}.")
        else:
            out.append((key, v))
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def _markdown(title: str, sections: list[_Block], base: Path) -> str:
    lines = [f"# {title}", ""]
    for name, content in sections:
        lines += [f"## {name}", ""]
        for item in content:
            if isinstance(item, _Table):
                cells = [item.header, ["---"] * len(item.header), *item.rows]
                lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in cells]
            elif isinstance(item, _Image):
                lines.append(f"![{item.caption}]({item.path.relative_to(base).as_posix()})")
            else:
                lines.append(item)
            lines.append("")
    return "\n".join(lines)


def _html(title: str, sections: list[_Block]) -> str:
    e = html.escape
    body = [f"<h1>{e(title)}</h1>"]
    for name, content in sections:
        body.append(f"<h2>{e(name)}</h2>")
        for item in content:
            if isinstance(item, _Table):
                head = "".join(f"<th>{e(c)}</th>" for c in item.header)
                rows = "".join(
                    "<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in item.rows
                )
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif isinstance(item, _Image):
                data = base64.b64encode(item.path.read_bytes()).decode("ascii")
                body.append(
                    f'<figure><img alt="{e(item.caption)}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{e(item.caption)}</figcaption></figure>"
                )
            else:
                body.append(f"<p>{e(item)}</p>")
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:0.5em 0}"
        "td,th{border:1px solid #ccc;padding:3px 10px;text-align:right}"
        "td:first-child,th:first-child{text-align:left}"
        "img{max-width:100%}figcaption{color:#666;font-size:90%}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )
