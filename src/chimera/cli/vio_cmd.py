"""``chimera vio``: stereo visual-inertial odometry on an EuRoC-format dataset (the system's
runner with loop closure and mapping off, the mesher on with ``--mesh``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer

from chimera.cli import options as opt
from chimera.cli.app import app, console

if TYPE_CHECKING:
    from chimera.system.config import ChimeraConfig
    from chimera.system.runner import RunResult


#: the choices typer offers (and checks) for --init
InitChoice = Literal["auto", "ground-truth"]

#: OpenCV's threads in a threaded run (``cv2.setNumThreads``; 1: the calling thread only). The
#: frame reader, the frontend and the backend process already keep both cores busy, so
#: OpenCV's pool (KLT, remap) only moved work between them, and its workers spin while they
#: wait for the next call: held-out room 1621, old and new alternating under load, the pool's
#: threads took 1.4-1.7 s of CPU and the frontend thread as much with the pool as without it,
#: whole command 34.3 / 29.7 s CPU -> 29.2 / 27.5 s. A sequential run (one stage thread, a
#: core to spare) keeps OpenCV's default.
OPENCV_THREADS_THREADED = 1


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
    dataset: opt.DatasetArg,
    config: Annotated[
        Path | None,
        opt.config_option(
            "YAML with frontend/backend/imu/init/incidents sections, or a whole "
            "`chimera config dump` file; unset keys keep their defaults."
        ),
    ] = None,
    output_dir: opt.StagedOutputDirOpt = Path("vio_output"),
    overwrite: opt.OverwriteOpt = False,
    init: Annotated[
        InitChoice,
        typer.Option(
            "--init",
            help="auto: static start or visual-inertial alignment; ground-truth: experiments only.",
        ),
    ] = "auto",
    progress: opt.ProgressOpt = True,
    mesh: bool = typer.Option(
        False, "--mesh", help="Build the local 3D mesh per keyframe: DIR/mesh_local.ply."
    ),
    mesh_per_keyframe: bool = typer.Option(
        False, "--mesh-per-keyframe", help="With --mesh, also keep DIR/meshes/mesh_<stamp>.ply."
    ),
    regularities: bool = typer.Option(
        False,
        "--regularities",
        help="Regular VIO: planes of the local mesh hold the landmarks on them (implies --mesh; "
        "config key vio.backend.regularities).",
    ),
    sequential: Annotated[
        bool,
        opt.sequential_option(
            "Frontend and backend in one thread, in order (deterministic); default: two threads."
        ),
    ] = False,
) -> None:
    """Track stereo features, fuse them with the IMU in a fixed-lag smoother, write trajectories."""
    from chimera.cli.process import configure_process, release_free_memory
    from chimera.cli.progress import progress_bar
    from chimera.errors import ConfigError, SolverError
    from chimera.io.euroc import EurocDataset
    from chimera.system.output_folder import OutputFolder
    from chimera.system.runner import run_system

    cfg = _load_config(config)
    out = OutputFolder(output_dir, overwrite, inputs=(dataset, config))  # before any work
    cfg.vio.init.method = init
    if regularities:
        if cfg.vio.backend.mode != "structureless":
            raise ConfigError("--regularities needs vio.backend.mode 'structureless'")
        cfg.vio.backend.regularities = True
    mesher = mesh or mesh_per_keyframe or cfg.vio.backend.regularities
    sc = cfg.system
    sc.mesher, sc.pose_graph, sc.loop_closure, sc.mapping = mesher, False, False, False
    if sequential:
        sc.sequential = True
    ds = EurocDataset.open(dataset)
    for line in ds.problems:
        console.print(f"[yellow]warning:[/] {line}", highlight=False, soft_wrap=True)
    configure_process(sc)
    if not sc.sequential:
        import cv2

        cv2.setNumThreads(OPENCV_THREADS_THREADED)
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
