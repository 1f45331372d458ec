"""``chimera vio``: stereo visual-inertial odometry on an EuRoC-format dataset (the system's
runner with loop closure and mapping off, the mesher on with ``--mesh``)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from chimera.cli.app import app, console

if TYPE_CHECKING:
    from chimera.system.config import ChimeraConfig
    from chimera.system.runner import RunResult


class InitChoice(StrEnum):
    auto = "auto"
    ground_truth = "ground-truth"


def _load_config(path: Path | None) -> ChimeraConfig:
    """A full ``chimera config dump`` file, or a VIO-only YAML (the ``vio`` section)."""
    from chimera.config import load_section, load_yaml
    from chimera.system.config import ChimeraConfig, load_config
    from chimera.vio.config import VioConfig

    if path is not None and "vio" in load_yaml(path):
        return load_config(path)
    return ChimeraConfig(vio=load_section(VioConfig, path))


@app.command(
    epilog="Example: [bold]chimera vio data/room --output-dir runs/room --mesh[/]  "
    "(writes trajectory.tum, trajectory_frames.tum, trajectory_imu.tum, timing.json, "
    "config.yaml, status.json; a failed or interrupted run keeps its outputs in "
    "DIR.failed-<time> / DIR.interrupted-<time>)",
)
def vio(
    dataset: Path = typer.Argument(
        ..., help="EuRoC-format dataset root (the folder holding mav0/)."
    ),
    config: Path | None = typer.Option(
        None,
        "--config",
        help="YAML with frontend/backend/imu/init/incidents sections, or a whole "
        "`chimera config dump` file; unset keys keep their defaults.",
    ),
    output_dir: Path = typer.Option(
        Path("vio_output"),
        "--output-dir",
        help="Where outputs go; written beside it and moved in only when the run succeeded.",
    ),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace an --output-dir holding other files than a finished run (only once this "
        "run has succeeded).",
    ),
    init: InitChoice = typer.Option(
        InitChoice.auto,
        "--init",
        help="auto: static start or visual-inertial alignment; ground-truth: experiments only.",
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    mesh: bool = typer.Option(
        False, "--mesh", help="Build the local 3D mesh per keyframe: DIR/mesh_local.ply."
    ),
    mesh_per_keyframe: bool = typer.Option(
        False, "--mesh-per-keyframe", help="With --mesh, also keep DIR/meshes/mesh_<stamp>.ply."
    ),
    sequential: bool = typer.Option(
        False,
        "--sequential",
        help="Frontend and backend in one thread, in order (deterministic); default: two threads.",
    ),
) -> None:
    """Track stereo features, fuse them with the IMU in a fixed-lag smoother, write trajectories."""
    from chimera.cli.process import configure_process, release_free_memory
    from chimera.cli.progress import progress_bar
    from chimera.errors import SolverError
    from chimera.io.euroc import EurocDataset
    from chimera.system.output_folder import OutputFolder
    from chimera.system.runner import run_system

    cfg = _load_config(config)
    out = OutputFolder(output_dir, overwrite, inputs=(dataset, config))  # before any work
    cfg.vio.init.method = init.value
    mesher = mesh or mesh_per_keyframe
    sc = cfg.system
    sc.mesher, sc.pose_graph, sc.loop_closure, sc.mapping = mesher, False, False, False
    if sequential:
        sc.sequential = True
    ds = EurocDataset.open(dataset)
    for line in ds.problems:
        console.print(f"[yellow]warning:[/] {line}", highlight=False, soft_wrap=True)
    configure_process(sc)
    with out.staged() as work:
        with progress_bar("vio", progress) as on_progress:
            res = run_system(
                ds, cfg, work, on_progress=on_progress, on_checkpoint=release_free_memory,
                keep_meshes=mesh_per_keyframe,
            )  # fmt: skip
        _print_summary(res)
        if res.trajectories.vio is None:
            raise SolverError(
                f"VIO never initialized on {dataset} (see status.json): the start was neither "
                "still nor trackable by stereo VO"
            )
    console.print(f"outputs in {output_dir}", highlight=False, soft_wrap=True)


def _print_summary(res: RunResult) -> None:
    t, s = res.timing, res.status
    inc = {k: v for k, v in s["incidents"].items() if v}
    console.print(
        f"{s['keyframes']} keyframes, init {s['initialization']['method']}; "
        f"frontend {t['frontend_per_frame'].get('mean_ms', 0):.1f} ms/frame, "
        f"backend {t['backend_per_keyframe'].get('mean_ms', 0):.1f} ms/KF, "
        f"real-time factor {t['real_time_factor'] or 0:.2f} ({t['mode']})"
        + (f"; incidents {inc}" if inc else ""),
        highlight=False,
    )
    if res.system.mesher is not None:
        m = res.system.mesher.summary()
        console.print(
            f"local mesh: {m['vertices']} vertices, {m['faces']} faces; mesher "
            f"{m['mesher_per_keyframe'].get('mean_ms', 0):.1f} ms/KF (mesh_stats.json)",
            highlight=False,
        )
