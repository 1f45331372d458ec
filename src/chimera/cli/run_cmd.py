"""``chimera run``: the full system on an EuRoC-format dataset, into a timestamped run folder."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer

from chimera.cli import options as opt
from chimera.cli.app import app, console

if TYPE_CHECKING:
    from chimera.system.runner import RunResult


@app.command(
    epilog="Example: [bold]chimera run data/room --output-dir runs --save-rrd runs/room.rrd[/]  "
    "(outputs in runs/latest/: trajectory.tum, trajectory_pgo.tum, mesh_local.ply, mesh.ply, "
    "semantic_mesh.ply, pose_graph.g2o, config.yaml, timing.json, metrics.json, report.md)",
)
def run(
    dataset: opt.DatasetArg,
    output_dir: Annotated[
        Path,
        opt.output_dir_option(
            "Each run goes to a new DIR/<timestamp>/; DIR/latest links the newest complete one."
        ),
    ] = Path("runs"),
    config: Annotated[
        Path | None,
        opt.config_option(
            "YAML configuration (see `chimera config dump`); unset keys keep their defaults."
        ),
    ] = None,
    viz: bool = typer.Option(False, "--viz", help="Live 3D view in the rerun viewer."),
    save_rrd: Path | None = typer.Option(
        None, "--save-rrd", help="Write a rerun recording (.rrd) of the run."
    ),
    sequential: Annotated[
        bool, opt.sequential_option("All stages in one thread, in order (deterministic).")
    ] = False,
    max_frames: int | None = typer.Option(
        None, "--max-frames", min=1, help="Stop after this many frames."
    ),
    progress: opt.ProgressOpt = True,
    no_eval: bool = typer.Option(
        False, "--no-eval", help="Skip the metrics against ground truth (the report is written)."
    ),
    depth: str | None = typer.Option(
        None,
        "--depth",
        metavar="{stereo,depth0}",
        help="Map depth: stereo (dense stereo, the default) or depth0 (the dataset's depth "
        "images; in synthetic data ground-truth depth). Overrides system.depth_source.",
    ),
) -> None:
    """VIO, local mesh, loop closures with robust PGO and the metric-semantic map, evaluated."""
    from chimera.cli.process import configure_process, release_free_memory
    from chimera.cli.progress import progress_bar
    from chimera.errors import SolverError
    from chimera.io.euroc import EurocDataset
    from chimera.system.config import load_config
    from chimera.system.run_folder import check_run_base, completed_run, create_run_folder
    from chimera.system.runner import run_system
    from chimera.viz.visualizer import make_visualizer

    cfg = load_config(config)
    check_run_base(output_dir)  # before any work
    if sequential:
        cfg.system.sequential = True
    if depth is not None:
        cfg.system.depth_source = check_depth_option(depth)
    ds = EurocDataset.open(dataset)
    for line in ds.problems:
        console.print(f"[yellow]warning:[/] {line}", highlight=False, soft_wrap=True)
    visualizer = make_visualizer(viz, save_rrd)
    run_dir = create_run_folder(output_dir)
    console.print(f"run folder {run_dir}", highlight=False, soft_wrap=True)
    configure_process(cfg.system)
    with completed_run(run_dir):  # latest moves here only if the run succeeds
        with progress_bar("run", progress) as on_progress:
            res = run_system(
                ds, cfg, run_dir, viz=visualizer, on_progress=on_progress,
                on_checkpoint=release_free_memory, max_frames=max_frames, evaluate=not no_eval,
            )  # fmt: skip
        if no_eval:
            from chimera.system.evaluation import write_run_report

            write_run_report(run_dir, res.system, res.timing)
        for note in res.notes:
            console.print(f"note: {note}", highlight=False, soft_wrap=True)
        print_summary(res)
        if res.trajectories.vio is None:
            raise SolverError(
                f"VIO never initialized on {dataset} (see {run_dir / 'status.json'}): the start "
                "was neither still nor trackable by stereo VO"
            )


def check_depth_option(depth: str) -> Literal["stereo", "depth0"]:
    """``--depth`` of run and demo: one of the two sources (auto stays a config choice)."""
    from chimera.errors import ConfigError

    if depth == "stereo":
        return "stereo"
    if depth == "depth0":
        return "depth0"
    raise ConfigError(f"--depth must be stereo or depth0, got {depth!r}")


def print_summary(res: RunResult) -> None:
    """Headline figures: speed, memory, and the metrics when ground truth exists."""
    t = res.timing
    c = t["output_counts"]
    console.print(
        f"{c.get('keyframe_state', 0)} keyframes, {c.get('loop_closures', 0)} loop closures, "
        f"{c.get('pgo_trajectory', 0)} PGO updates; real-time factor "
        f"{t['real_time_factor'] or 0:.2f} ({t['mode']}), "
        f"peak RSS {t['memory']['peak_rss_mb']:.0f} MB",
        highlight=False,
        soft_wrap=True,
    )
    m = res.metrics
    if m:
        parts = []
        for name in ("vio", "pgo"):
            if "ate" in m[name]:
                parts.append(f"ATE {name} {m[name]['ate']['rmse']:.3f} m")
        if "accuracy_rmse" in m["map"]:
            parts.append(f"map RMSE {m['map']['accuracy_rmse']:.3f} m")
            if m["map"].get("miou") is not None:
                parts.append(f"mIoU {m['map']['miou']:.3f}")
            if "depth" in m["map"]:
                parts.append(f"map depth: {m['map']['depth']}")
        console.print(", ".join(parts), highlight=False, soft_wrap=True)
    console.print(f"outputs in {res.run_dir}", highlight=False, soft_wrap=True)
