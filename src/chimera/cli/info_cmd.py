"""``chimera info``: summarize an EuRoC-format dataset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from chimera.cli.app import app, console

if TYPE_CHECKING:
    from chimera.io.euroc import EurocDataset


def dataset_summary(ds: EurocDataset) -> dict[str, Any]:
    """Counts, spans and flags of a dataset, as JSON-ready values."""
    import numpy as np

    from chimera.io.euroc import ns_to_seconds

    gt = ds.ground_truth
    stereo = ds.stereo_stamps_ns
    imu = ds.imu_stamps_ns
    in_gt = 0
    if gt is not None:
        in_gt = int(np.count_nonzero((stereo >= gt.stamps_ns[0]) & (stereo <= gt.stamps_ns[-1])))
    gt_points = ds.gt_points()
    return {
        "root": str(ds.root),
        "cam0_frames": ds.stream_size("cam0"),
        "cam1_frames": ds.stream_size("cam1"),
        "stereo_pairs": len(ds),
        "start_s": float(ns_to_seconds(stereo[0])),
        "duration_s": ds.duration_s,
        "resolution": list(ds.cam0.resolution),
        "camera_rate_hz": ds.cam0.rate_hz,
        "imu_samples": len(imu),
        "imu_rate_hz": ds.imu.rate_hz,
        "imu_duration_s": float(imu[-1] - imu[0]) * 1e-9,
        "has_ground_truth": gt is not None,
        "ground_truth_poses": 0 if gt is None else len(gt),
        "ground_truth_columns": 0 if gt is None else (17 if gt.velocities is not None else 8),
        "frames_in_ground_truth": in_gt,
        "has_depth": ds.has_depth,
        "depth_frames": ds.stream_size("depth0"),
        "has_semantics": ds.has_semantics,
        "semantic_frames": ds.stream_size("semantic0"),
        "labels": 0 if ds.labels is None else len(ds.labels),
        "gt_points": 0 if gt_points is None else len(gt_points[0]),
        "problems": list(ds.problems),
    }


def check_images(ds: EurocDataset) -> list[str]:
    """Decode every image of every stereo frame; one line per unreadable or mis-sized file."""
    from rich.progress import Progress

    from chimera.errors import DataError

    bad: list[str] = []
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("checking images", total=len(ds))
        for frame in ds:
            for name in ("left", "right", "depth", "semantic"):
                try:
                    getattr(frame, name)
                except DataError as e:
                    bad.append(str(e))
            progress.advance(task)
    return bad


def _table(s: dict[str, Any]) -> Table:
    title = f"dataset {escape(s['root'])}"
    table = Table(title=title, title_justify="left", show_header=False)
    table.add_column("item", style="bold")
    table.add_column("value")
    rows = [
        ("cam0 / cam1 frames", f"{s['cam0_frames']} / {s['cam1_frames']}"),
        ("stereo pairs", f"{s['stereo_pairs']}  ({s['resolution'][0]}x{s['resolution'][1]}, "
         f"{s['camera_rate_hz']:g} Hz)"),
        ("duration", f"{s['duration_s']:.3f} s from t = {s['start_s']:.6f} s"),
        ("IMU samples", f"{s['imu_samples']}  ({s['imu_rate_hz']:g} Hz, "
         f"{s['imu_duration_s']:.3f} s)"),
        ("ground truth", f"{s['ground_truth_poses']} poses, {s['ground_truth_columns']} columns, "
         f"covers {s['frames_in_ground_truth']} frames" if s["has_ground_truth"] else "no"),
        ("depth0", f"{s['depth_frames']} images" if s["has_depth"] else "no"),
        ("semantic0", f"{s['semantic_frames']} images, {s['labels']} labels"
         if s["has_semantics"] else "no"),
        ("labelled GT points", str(s["gt_points"]) if s["gt_points"] else "no"),
        ("problems", str(len(s["problems"])) if s["problems"] else "none"),
    ]  # fmt: skip
    for item, value in rows:
        table.add_row(item, value)
    return table


@app.command(
    epilog="Example: [bold]chimera info ../shared/data/euroc_v101_micro[/]  "
    "(or [bold]--json[/] for scripts, [bold]--check-images[/] to decode every PNG)",
)
def info(
    dataset: Path = typer.Argument(..., help="EuRoC dataset root (the folder holding mav0/)."),
    json_out: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
    images: bool = typer.Option(
        False, "--check-images", help="Also decode every image (slow; finds unreadable PNGs)."
    ),
) -> None:
    """Summarize a dataset: frames, IMU samples, duration, ground truth, and every problem found."""
    from chimera.errors import DataError
    from chimera.io.euroc import EurocDataset

    ds = EurocDataset.open(dataset)
    if images:
        bad = check_images(ds)
        if bad:
            raise DataError("\n".join(bad))
    summary = dataset_summary(ds)
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
        return
    Console().print(_table(summary))
    for line in summary["problems"]:
        console.print(f"[yellow]problem:[/] {escape(line)}", highlight=False, soft_wrap=True)
