"""``chimera eval ate|rpe|map``: score trajectories and maps against ground truth."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from chimera.cli import options as opt
from chimera.cli.app import console, eval_app

if TYPE_CHECKING:
    from chimera.eval.map_metrics import MapMetrics
    from chimera.eval.trajectory_metrics import TrajectoryErrors

stdout = Console()


#: the choices typer offers for --align and --delta-unit (eval.trajectory_metrics' Align and
#: DeltaUnit, spelled here so that the CLI loads without evo)
AlignChoice = Literal["se3", "sim3", "none"]
DeltaUnitChoice = Literal["m", "s", "frames"]


GT_HELP = (
    "Ground truth: a TUM file, an EuRoC ground-truth CSV, or a dataset folder (holding mav0/)."
)
EST_HELP = "Estimated trajectory, TUM format (timestamp tx ty tz qx qy qz qw, seconds)."
MAX_DIFF_HELP = "Largest time difference \\[s] at which an estimated and a true pose are paired."
#: the two trajectories and the pairing tolerance, alike for ate and rpe
GtArg = Annotated[Path, typer.Argument(help=GT_HELP)]
EstArg = Annotated[Path, typer.Argument(help=EST_HELP)]
MaxTimeDiffOpt = Annotated[float, typer.Option("--max-time-diff", help=MAX_DIFF_HELP)]


def trajectory_table(rows: Sequence[tuple[str, TrajectoryErrors]]) -> Table:
    """One row per result: translation statistics in metres, the rotation RMSE in degrees.

    80 columns wide at most; std and min are in the JSON.
    """
    table = Table(title="trajectory error \\[m]", title_justify="left")
    for col in ("metric", "rmse", "mean", "median", "max", "rot rmse \\[°]", "pairs"):
        table.add_column(col, justify="left" if col == "metric" else "right", no_wrap=True)
    for name, r in rows:
        s = r.stats
        rot = r.summary()["rotation_deg"]["rmse"]
        table.add_row(
            name,
            *(f"{s[k]:.4f}" for k in ("rmse", "mean", "median", "max")),
            f"{rot:.3f}",
            str(r.pairs),
        )
    return table


def map_table(m: MapMetrics) -> Table:
    table = Table(title=f"map accuracy (threshold {m.threshold:g} m)", title_justify="left")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in m.table_rows():
        table.add_row(name, value)
    return table


def _label(r: TrajectoryErrors) -> str:
    if r.kind == "ate":
        return f"ATE {r.align}"
    return f"RPE {r.delta:g} {r.delta_unit}" + ("" if r.align == "none" else f" {r.align}")


@eval_app.command(
    epilog="Example: [bold]chimera eval ate data/V1_01_easy runs/latest/trajectory.tum "
    "--align se3 --output-dir eval[/]",
)
def ate(
    gt: GtArg,
    est: EstArg,
    align: Annotated[
        AlignChoice,
        typer.Option("--align", help="se3 (stereo/VIO), sim3 (monocular: also scale), none."),
    ] = "se3",
    max_time_diff: MaxTimeDiffOpt = 0.01,
    output_dir: Annotated[Path, opt.output_dir_option("Where ate.json/png go.", short=True)] = Path(
        "."
    ),
) -> None:
    """Absolute trajectory error: associate stamps, align (Umeyama), score every pose."""
    from chimera.eval.trajectory_metrics import ate as compute_ate

    _score(compute_ate, gt, est, output_dir, align=align, max_time_diff=max_time_diff)


@eval_app.command(
    epilog="Example: [bold]chimera eval rpe gt.tum est.tum --delta 1 --delta-unit m[/]",
)
def rpe(
    gt: GtArg,
    est: EstArg,
    delta: float = typer.Option(1.0, "--delta", help="Distance between the two poses of a pair."),
    delta_unit: Annotated[
        DeltaUnitChoice, typer.Option("--delta-unit", help="m (travelled path), s, or frames.")
    ] = "m",
    align: Annotated[
        AlignChoice,
        typer.Option("--align", help="Rigid alignment leaves RPE unchanged; sim3 fixes scale."),
    ] = "none",
    max_time_diff: MaxTimeDiffOpt = 0.01,
    output_dir: Annotated[Path, opt.output_dir_option("Where rpe.json/png go.", short=True)] = Path(
        "."
    ),
) -> None:
    """Relative pose error (drift) over consecutive pose pairs DELTA apart."""
    from chimera.eval.trajectory_metrics import rpe as compute_rpe

    _score(
        compute_rpe,
        gt,
        est,
        output_dir,
        delta=delta,
        delta_unit=delta_unit,
        align=align,
        max_time_diff=max_time_diff,
    )


def _score(
    compute: Callable[..., TrajectoryErrors], gt: Path, est: Path, output_dir: Path, **options: Any
) -> None:
    """Score ``est`` against ``gt`` with ``compute`` (ate or rpe) and report; the output folder is
    checked before any trajectory is read."""
    from chimera.eval.trajectory_metrics import load_trajectory
    from chimera.io.atomic import check_output_dir

    check_output_dir(output_dir)
    _report(compute(load_trajectory(gt), load_trajectory(est), **options), output_dir, gt, est)


def _report(result: TrajectoryErrors, output_dir: Path, gt: Path, est: Path) -> None:
    from chimera.eval.results import save_trajectory_result

    json_path, png_path = save_trajectory_result(
        result,
        output_dir,
        extra={"gt": str(gt), "est": str(est)},
        title=f"{est.name} vs {gt.name}",
    )
    stdout.print(trajectory_table([(_label(result), result)]))
    console.print(f"wrote {escape(str(json_path))} and {escape(str(png_path))}", highlight=False)


@eval_app.command(
    name="map",
    epilog="Example: [bold]chimera eval map runs/latest/semantic_mesh.ply "
    "data/room/semantics/gt_labeled_points.npz --labels data/room/semantics/labels.csv[/]",
)
def map_(
    mesh: Path = typer.Argument(..., help="Reconstructed mesh (PLY); its vertices are scored."),
    gt_points: Path = typer.Argument(
        ..., help="Ground-truth surface points: .npz with points (N,3) and labels (N,)."
    ),
    labels: Path | None = typer.Option(
        None,
        "--labels",
        help="labels.csv (id,name,red,green,blue) to read vertex labels from the mesh colours "
        "when the PLY has no per-vertex 'label' property.",
    ),
    threshold: float = typer.Option(0.05, "--threshold", help="Inlier distance \\[m]."),
    output_dir: Annotated[Path, opt.output_dir_option("Where map.json goes.", short=True)] = Path(
        "."
    ),
) -> None:
    """Map accuracy and completeness, and semantic accuracy and mIoU by nearest-neighbour labels."""
    from chimera.eval.map_metrics import evaluate_map_files
    from chimera.io.atomic import atomic_write_json, check_output_dir

    check_output_dir(output_dir)

    metrics = evaluate_map_files(mesh, gt_points, labels, threshold)
    json_path = output_dir / "map.json"
    atomic_write_json(json_path, {**metrics.summary(), "mesh": str(mesh), "gt": str(gt_points)})
    stdout.print(map_table(metrics))
    console.print(f"wrote {escape(str(json_path))}", highlight=False)
