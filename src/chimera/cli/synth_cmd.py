"""``chimera synth``: write a synthetic EuRoC-format visual-inertial dataset."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from chimera.cli.app import app, console


@app.command(
    epilog=(
        "Examples: [bold]chimera synth data/room --scene room --duration 30 --seed 0[/]\n\n"
        "[bold]chimera synth data/v102 --motion-from V1_02/state_groundtruth_estimate0/data.csv "
        "--imu-from V1_02/imu0/data.csv --impair difficult[/]"
    ),
)
def synth(
    out_dir: Path = typer.Argument(..., help="Dataset root to create (mav0/ goes inside)."),
    scene: str = typer.Option(
        "room", "--scene", help="Scene: room (10x8x4 m) or warehouse (30x20x8 m)."
    ),
    duration: float | None = typer.Option(
        None,
        "--duration",
        help="Sequence length in seconds (default 30; semi-real: the whole recording).",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of layout, textures, motion and noise."),
    scale: float = typer.Option(1.0, "--scale", help="Image scale (1 = 752x480 EuRoC size)."),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an earlier chimera synth dataset at OUT_DIR."
    ),
    motion_from: Path | None = typer.Option(
        None,
        "--motion-from",
        help="Semi-real: follow this 17-column EuRoC ground truth (state_groundtruth_estimate0).",
    ),
    imu_from: Path | None = typer.Option(
        None, "--imu-from", help="Semi-real: copy these EuRoC imu0/data.csv rows unchanged."
    ),
    impair: str = typer.Option(
        "none",
        "--impair",
        help="Impairment preset: none, difficult (exposure, vignetting, blur, noise, "
        "textureless patches, 2D label failures) or difficult-miscalibrated.",
    ),
    impair_config: Path | None = typer.Option(
        None,
        "--impair-config",
        help="YAML of impairment knobs (overrides --impair; see impairments.yaml of a dataset).",
    ),
) -> None:
    """Render stereo images, depth and labels, and simulate IMU and ground truth (EuRoC layout).

    With --motion-from and --imu-from the sequence is semi-real: real IMU rows copied verbatim,
    real motion shifted into a scene built around the path, cameras every 10th IMU stamp.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from chimera.datasets import generate, load_impairments

    impairments = load_impairments(impair, impair_config)

    columns = (
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("frames"),
        TextColumn("{task.fields[fps]:5.1f} fps"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task(f"{scene}: scene, IMU, GT points", total=None, fps=0.0)
        first = [0.0]

        def on_frame(done: int, total: int) -> None:
            now = time.perf_counter()
            if done == 1:
                first[0] = now
                progress.update(task, description=f"{scene}: rendering")
            fps = (done - 1) / (now - first[0]) if done > 1 else 0.0
            progress.update(task, completed=done, total=total, fps=fps)

        report = generate(
            out_dir,
            scene=scene,
            duration=duration,
            seed=seed,
            scale=scale,
            overwrite=overwrite,
            on_frame=on_frame,
            impairments=impairments,
            motion_from=motion_from,
            imu_from=imu_from,
        )
    console.print(
        f"wrote [bold]{report.path}[/]: {report.frames} stereo frames, {report.imu_samples} IMU "
        f"samples, {report.gt_points} labelled GT points in {report.seconds:.1f} s"
    )
