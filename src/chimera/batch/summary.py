"""The batch's one table: ``summary.csv`` (every number at full precision), ``summary.md``
(the same rows, readable, plus the mean over repeats) and ``plots/``."""

from __future__ import annotations

import csv
import io
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from chimera.batch.jobs import Job
from chimera.io.atomic import atomic_write_text

# the metric plotted per command: what a sweep of that command is usually judged by
PRIMARY = {
    "vio": "ate_rmse_m",
    "run": "pgo_ate_rmse_m",
    "map": "map_accuracy_rmse",
    "pgo": "objective",
}
FIXED = ["job_id", "dataset", "repeat", "status", "attempts"]
TAIL = ["wall_s", "rtf", "peak_rss_mb", "error"]


def setting_label(overrides: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in overrides.items()) or "defaults"


def rows(jobs: Sequence[Job], results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per job in suite order; a job with no result (batch interrupted) is 'missing'."""
    out = []
    for job in jobs:
        r = results.get(job.job_id, {"status": "missing", "metrics": {}})
        row: dict[str, Any] = {
            "job_id": job.job_id,
            "dataset": job.dataset_name,
            "repeat": job.repeat,
            "status": r.get("status"),
            "attempts": r.get("attempts"),
        }
        row.update(job.overrides)
        row.update(r.get("metrics") or {})
        for k in TAIL:
            row[k] = r.get(k)
        out.append(row)
    return out


def columns(jobs: Sequence[Job], table: list[dict[str, Any]]) -> list[str]:
    grid = list(dict.fromkeys(k for j in jobs for k in j.overrides))
    known = set(FIXED) | set(grid) | set(TAIL)
    metrics = list(dict.fromkeys(k for row in table for k in row if k not in known))
    return [*FIXED, *grid, *metrics, *TAIL]


def write_summary(
    out_dir: Path, command: str, jobs: Sequence[Job], results: dict[str, dict[str, Any]]
) -> list[dict[str, Any]]:
    """Write summary.csv, summary.md and plots/; return the rows."""
    table = rows(jobs, results)
    cols = columns(jobs, table)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, cols, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({k: _csv(row.get(k)) for k in cols})
    atomic_write_text(out_dir / "summary.csv", buf.getvalue())
    atomic_write_text(out_dir / "summary.md", _markdown(command, jobs, table, cols))
    plot(out_dir / "plots", command, jobs, table)
    return table


def _csv(v: Any) -> Any:
    return "" if v is None else repr(v) if isinstance(v, float) else v


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "\\|")


def _markdown(
    command: str, jobs: Sequence[Job], table: list[dict[str, Any]], cols: list[str]
) -> str:
    ok = sum(r["status"] == "ok" for r in table)
    lines = [
        f"# Batch summary: chimera {command}",
        "",
        f"{len(table)} jobs: {ok} ok, {len(table) - ok} failed or missing.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in table]
    groups = _groups(jobs, table, PRIMARY[command])
    if any(len(v) > 1 for v in groups.values()):
        lines += ["", f"## {PRIMARY[command]} over repeats", ""]
        lines += [
            "| dataset | setting | n | mean | std | min | max |",
            "|---|---|---|---|---|---|---|",
        ]
        for (ds, setting), vals in groups.items():
            if vals:
                sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
                lines.append(
                    f"| {ds} | {setting} | {len(vals)} | {statistics.fmean(vals):.4g} | "
                    f"{sd:.4g} | {min(vals):.4g} | {max(vals):.4g} |"
                )
    return "\n".join(lines) + "\n"


def _groups(
    jobs: Sequence[Job], table: list[dict[str, Any]], metric: str
) -> dict[tuple[str, str], list[float]]:
    """(dataset, setting) → the metric's finite values over repeats, in suite order."""
    out: dict[tuple[str, str], list[float]] = {}
    for job, row in zip(jobs, table, strict=True):
        vals = out.setdefault((job.dataset_name, setting_label(job.overrides)), [])
        v = row.get(metric)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            vals.append(float(v))
    return out


def plot(
    plot_dir: Path, command: str, jobs: Sequence[Job], table: list[dict[str, Any]]
) -> list[Path]:
    """``<metric>.png``: mean per dataset per setting (grouped bars, repeat range as error bars);
    ``<metric>_box.png`` with repeats: one box per dataset and setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    metric = PRIMARY[command]
    groups = _groups(jobs, table, metric)
    if not any(groups.values()):
        return []
    plot_dir.mkdir(parents=True, exist_ok=True)
    datasets = list(dict.fromkeys(d for d, _ in groups))
    settings = list(dict.fromkeys(s for _, s in groups))
    written = []
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(datasets) * len(settings)), 4.5))
    width = 0.8 / len(settings)
    x = np.arange(len(datasets))
    for i, s in enumerate(settings):
        vals = [groups.get((d, s), []) for d in datasets]
        mean = [statistics.fmean(v) if v else np.nan for v in vals]
        lo = [m - min(v) if v else 0.0 for m, v in zip(mean, vals, strict=True)]
        hi = [max(v) - m if v else 0.0 for m, v in zip(mean, vals, strict=True)]
        ax.bar(
            x + (i - (len(settings) - 1) / 2) * width,
            mean,
            width,
            yerr=[lo, hi],
            capsize=3,
            label=s,
        )
    ax.set_xticks(x, datasets, rotation=20, ha="right")
    ax.set_ylabel(metric)
    ax.set_title(f"chimera {command}: {metric} per dataset and setting")
    ax.legend(fontsize="small")
    fig.tight_layout()
    written.append(plot_dir / f"{metric}.png")
    _save(fig, written[-1])
    if any(len(v) > 1 for v in groups.values()):
        keys = [k for k, v in groups.items() if v]
        fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(keys)), 4.5))
        ax.boxplot([groups[k] for k in keys])
        ax.set_xticks(
            range(1, len(keys) + 1),
            [f"{d}\n{s}" for d, s in keys],
            fontsize="small",
            rotation=20,
            ha="right",
        )
        ax.set_ylabel(metric)
        ax.set_title(f"chimera {command}: {metric} over repeats")
        fig.tight_layout()
        written.append(plot_dir / f"{metric}_box.png")
        _save(fig, written[-1])
    return written


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    from chimera.io.atomic import atomic_open

    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=100)
    plt.close(fig)
