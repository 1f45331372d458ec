"""``chimera vio``: stereo visual-inertial odometry on an EuRoC-format dataset."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from chimera.cli.app import app, console

if TYPE_CHECKING:
    from chimera.vio.config import VioConfig


class InitChoice(StrEnum):
    auto = "auto"
    ground_truth = "ground-truth"


def _load_config(path: Path | None) -> VioConfig:
    """A VIO-only YAML, or a full ``chimera config dump`` file (its ``vio`` section)."""
    from chimera.config import load_section, load_yaml
    from chimera.vio.config import VioConfig

    if path is not None and "vio" in load_yaml(path):
        from chimera.system.config import load_config

        return load_config(path).vio
    return load_section(VioConfig, path)


@app.command(
    epilog="Example: [bold]chimera vio data/room --output-dir runs/room --mesh[/]  "
    "(writes trajectory.tum, trajectory_frames.tum, trajectory_imu.tum, timing.json, "
    "config.yaml, status.json)",
)
def vio(
    dataset: Path = typer.Argument(
        ..., help="EuRoC-format dataset root (the folder holding mav0/)."
    ),
    config: Path | None = typer.Option(
        None,
        "--config",
        help="YAML with frontend/backend/imu/init/pipeline sections "
        "(see `chimera config`); unset keys keep their defaults.",
    ),
    output_dir: Path = typer.Option(Path("vio_output"), "--output-dir", help="Where outputs go."),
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
) -> None:
    """Track stereo features, fuse them with the IMU in a fixed-lag smoother, write trajectories."""
    from chimera.errors import SolverError
    from chimera.io.euroc import EurocDataset
    from chimera.vio.runner import run_vio

    cfg = _load_config(config)
    cfg.init.method = init.value
    ds = EurocDataset.open(dataset)
    for line in ds.problems:
        console.print(f"[yellow]warning:[/] {line}", highlight=False, soft_wrap=True)
    mesher = None
    if mesh or mesh_per_keyframe:
        from chimera.mesher.writer import KeyframeMeshWriter

        mesher = KeyframeMeshWriter(output_dir, per_keyframe=mesh_per_keyframe)
    try:
        res = run_vio(ds, cfg, output_dir, progress=progress, on_state=mesher)
    finally:
        if mesher is not None:
            mesher.write_summary()
    t, s = res.timing, res.status
    inc = {k: v for k, v in s["incidents"].items() if v}
    console.print(
        f"{s['keyframes']} keyframes, init {s['initialization']['method']}; "
        f"frontend {t['frontend_per_frame'].get('mean_ms', 0):.1f} ms/frame, "
        f"backend {t['backend_per_keyframe'].get('mean_ms', 0):.1f} ms/KF, "
        f"real-time factor {t['real_time_factor'] or 0:.2f}"
        + (f"; incidents {inc}" if inc else ""),
        highlight=False,
    )
    if mesher is not None:
        m = mesher.summary()
        console.print(
            f"local mesh: {m['vertices']} vertices, {m['faces']} faces; mesher "
            f"{m['mesher_per_keyframe'].get('mean_ms', 0):.1f} ms/KF (mesh_stats.json)",
            highlight=False,
        )
    console.print(f"outputs in {output_dir}", highlight=False)
    if res.keyframes is None:
        raise SolverError(
            f"VIO never initialized on {dataset} (see {output_dir / 'status.json'}): the start "
            "was neither still nor trackable by stereo VO"
        )
