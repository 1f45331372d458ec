"""``chimera map``: metric-semantic TSDF map and meshes of a sequence (the system's runner with
known poses in place of the VIO, and only mapping on)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from chimera.cli.app import app, console


@app.command(
    "map",
    epilog="Example: [bold]chimera map data/room --ground-truth-poses --output-dir out/map[/]",
)
def map_command(
    dataset: Path = typer.Argument(
        ..., help="EuRoC-format dataset root (the folder holding mav0/)."
    ),
    trajectory: Path | None = typer.Option(
        None, "--trajectory", help="TUM file of body poses T_world_body (e.g. from chimera vio)."
    ),
    ground_truth_poses: bool = typer.Option(
        False, "--ground-truth-poses", help="Use the dataset's ground-truth body poses."
    ),
    depth: str | None = typer.Option(
        None, "--depth", help="Depth source: depth0 (default) or stereo (SGBM on cam0/cam1)."
    ),
    voxel_size: float | None = typer.Option(
        None, "--voxel-size", help="Voxel edge in metres (default 0.05)."
    ),
    output_dir: Path = typer.Option(
        Path("map_output"),
        "--output-dir",
        help="Folder for the outputs; written beside it and moved in only when the run succeeded.",
    ),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace an --output-dir holding other files than a finished run (only once this "
        "run has succeeded).",
    ),
    config: Path | None = typer.Option(
        None, "--config", help="YAML MappingConfig overriding defaults."
    ),
    stride: int | None = typer.Option(None, "--stride", help="Integrate every n-th frame."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    sequential: bool = typer.Option(
        False,
        "--sequential",
        help="Read and fuse in one thread (default: frames are read while others are fused).",
    ),
) -> None:
    """Fuse depth + labels into a sparse TSDF; write the semantic and grey meshes and stats."""
    from pydantic import ValidationError

    from chimera.cli.process import configure_process, release_free_memory
    from chimera.cli.progress import progress_bar
    from chimera.config import dump_yaml, format_validation_error, load_section
    from chimera.errors import ConfigError, DataError, SolverError
    from chimera.io.euroc import EurocDataset, ns_to_seconds
    from chimera.io.tum import read_tum
    from chimera.semantics.config import MappingConfig
    from chimera.semantics.poses import interpolate_poses
    from chimera.system.config import ChimeraConfig, SystemConfig
    from chimera.system.output_folder import OutputFolder
    from chimera.system.runner import run_system
    from chimera.system.stages import PoseSourceStage

    if (trajectory is None) == (not ground_truth_poses):
        raise ConfigError("give exactly one of --trajectory TRAJ.tum and --ground-truth-poses")
    if depth not in (None, "depth0", "stereo"):
        raise ConfigError(f"--depth must be depth0 or stereo, got {depth!r}")
    cfg = load_section(MappingConfig, config)
    out = OutputFolder(output_dir, overwrite, inputs=(dataset, trajectory))  # before any work
    overrides: dict[str, object] = {}
    if depth is not None:
        overrides["depth_source"] = depth
    if voxel_size is not None:
        overrides["voxel_size"] = voxel_size
    if stride is not None:
        overrides["frame_stride"] = stride
    try:
        cfg = MappingConfig.model_validate({**cfg.model_dump(), **overrides})
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "chimera map options")) from None

    ds = EurocDataset.open(dataset)
    for p in ds.problems:
        console.print(f"[yellow]warning:[/] {p}")
    if ground_truth_poses:
        if ds.ground_truth is None:
            raise DataError("dataset has no ground truth (use --trajectory)", ds.root / "mav0")
        traj = ds.ground_truth.trajectory()
        source = "ground truth"
    else:
        assert trajectory is not None
        traj = read_tum(trajectory)
        source = str(trajectory)
    poses, have_pose = interpolate_poses(traj, ns_to_seconds(ds.stereo_stamps_ns))
    if not have_pose.any():
        raise DataError(
            "no camera frame lies within the trajectory's time span", trajectory or dataset
        )
    system = SystemConfig(
        sequential=sequential, mesher=False, pose_graph=False, loop_closure=False, mapping=True,
        depth_source=cfg.depth_source,
    )  # fmt: skip
    full = ChimeraConfig(mapping=cfg, system=system)
    configure_process(system)
    with out.staged() as work:
        with progress_bar("map", progress) as on_progress:
            res = run_system(
                ds, full, work, poses=PoseSourceStage(poses, have_pose, source),
                on_progress=on_progress, on_checkpoint=release_free_memory, config_name=None,
            )  # fmt: skip
        dump_yaml(cfg, work / "map_config.yaml")
        if not (work / "map_stats.json").is_file():
            raise SolverError("no frame could be integrated into the map (see status.json)")
        stats = json.loads((work / "map_stats.json").read_text())
    console.print(
        f"{stats['frames']} frames, {stats['ms_per_frame_mean']:.1f} ms/frame mean "
        f"({stats['ms_per_frame_p95']:.1f} p95; CPU {stats['cpu_ms_per_frame_mean']:.1f}), "
        f"{stats['blocks']} blocks, "
        f"{stats['memory_mb']:.1f} MB, {stats['surface_area_m2']:.1f} m² surface, "
        f"{stats['mesh_vertices']} vertices -> {output_dir} ({res.timing['mode']})"
    )
