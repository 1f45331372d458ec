"""``chimera demo``: the one-command tour (``make demo``).

Synthesizes a ~30 s world (EuRoC layout, with depth, labels and ground truth) and runs the full
system on it (``chimera run``: VIO, local mesh, loop closures with robust PGO, metric-semantic
map from dense stereo unless ``--depth depth0``), then prints where the outputs went and the
headline metrics against the ground truth.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from chimera.cli import options as opt
from chimera.cli.app import app, console


@app.command(
    epilog="Example: [bold]chimera demo --output-dir demo_output --duration 30 --seed 1[/]",
)
def demo(
    output_dir: Annotated[Path, opt.output_dir_option("Output folder.", short=True)] = Path(
        "demo_output"
    ),
    duration: float = typer.Option(
        30.0, "--duration", help="Length of the synthetic flight \\[s]."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the world, its motion and sensor noise."),
    image_scale: float = typer.Option(
        0.5, "--image-scale", help="Image scale (1: 752x480 EuRoC size; 0.5 keeps it < 3 min)."
    ),
    depth: str = typer.Option(
        "stereo",
        "--depth",
        metavar="{stereo,depth0}",
        help="Map depth: stereo (dense stereo) or depth0 (the renderer's exact depth, i.e. "
        "ground-truth depth).",
    ),
) -> None:
    """Synthesize a world, run the whole system on it, and show where everything went."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from chimera.cli.process import configure_process, release_free_memory
    from chimera.cli.progress import progress_bar
    from chimera.cli.run_cmd import check_depth_option, print_summary
    from chimera.datasets import generate
    from chimera.io.atomic import check_output_dir
    from chimera.io.euroc import EurocDataset
    from chimera.system.config import ChimeraConfig
    from chimera.system.run_folder import check_run_base, completed_run, create_run_folder
    from chimera.system.runner import run_system

    depth_source = check_depth_option(depth)
    dataset, runs = output_dir / "dataset", output_dir / "runs"
    check_output_dir(dataset)  # before any work
    check_run_base(runs)
    start = time.perf_counter()
    columns = (BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*Progress.get_default_columns()[:1], *columns, console=console) as progress:
        task = progress.add_task(f"synthesizing {dataset}", total=None)
        generate(
            dataset,
            scene="room",
            duration=duration,
            seed=seed,
            scale=image_scale,
            overwrite=True,
            on_frame=lambda done, total: progress.update(task, completed=done, total=total),
        )
    synthesis_s = time.perf_counter() - start

    run_dir = create_run_folder(runs)
    cfg = ChimeraConfig()
    cfg.system.depth_source = depth_source
    configure_process(cfg.system)
    with completed_run(run_dir), progress_bar("run") as on_progress:  # latest: complete runs only
        res = run_system(
            EurocDataset.open(dataset), cfg, run_dir, on_progress=on_progress,
            on_checkpoint=release_free_memory, evaluate=True,
        )  # fmt: skip
    print_summary(res)
    console.print(
        f"[bold]demo done[/] in {time.perf_counter() - start:.1f} s "
        f"(synthesis {synthesis_s:.1f} s, pipeline {res.timing['total_wall_s']:.1f} s)"
    )
    for what, path in (
        ("dataset (EuRoC format)", dataset),
        ("run folder", run_dir),
        ("  (also at)", runs / "latest"),
        ("trajectories (TUM)", run_dir / "trajectory.tum"),
        ("", run_dir / "trajectory_pgo.tum"),
        ("meshes (PLY)", run_dir / "semantic_mesh.ply"),
        ("", run_dir / "mesh_local.ply"),
        ("metrics", run_dir / "metrics.json"),
        ("report", run_dir / "report.md"),
        ("", run_dir / "report.html"),
    ):
        console.print(f"  {what:<24} {path}", highlight=False, soft_wrap=True)
