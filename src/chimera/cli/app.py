"""The Typer application and its sub-groups; command modules attach themselves here.

Heavy imports (GTSAM, OpenCV, numba) happen inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import typer
from rich.console import Console

from chimera import __version__

console = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"chimera {__version__}")
        raise typer.Exit()


EXAMPLES = "\n\n".join(
    [
        "[bold]Worked examples[/]",
        "chimera demo  [dim]# synthesize a world and run the whole system on it[/]",
        "chimera synth data/room --scene room --duration 30 --seed 1",
        "chimera info data/room --json",
        "chimera vio data/room --output-dir out/vio",
        "chimera run data/room --output-dir runs --save-rrd runs/room.rrd",
        "chimera map data/room --ground-truth-poses --depth depth0 --output-dir out/map",
        "chimera pgo sphere2500.g2o --solver sesync --output out.g2o --report r.json",
        "chimera pgo graph.g2o --robust pcm+gnc --certify --report robust.json",
        "chimera register src.ply dst.ply --noise-bound 0.01",
        "chimera locate box.ply runs/latest/semantic_mesh.ply --label box --max-instances 4",
        "chimera eval ate data/room out/vio/trajectory.tum --align se3",
        "chimera eval rpe data/room out/vio/trajectory.tum --delta 1 --delta-unit m",
        "chimera eval map out/map/semantic_mesh.ply gt_labeled_points.npz --labels labels.csv",
        "chimera batch suite.yaml --output-dir sweep --workers 2  [dim]# datasets × settings[/]",
        "chimera config dump chimera.yaml",
    ]
)

app = typer.Typer(
    name="chimera",
    help="Metric-semantic visual-inertial SLAM: stereo VIO, mesh, robust loop closures, "
    "certifiable pose-graph optimization and semantic mapping.",
    rich_markup_mode="rich",
    epilog=EXAMPLES,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
eval_app = typer.Typer(
    help="Evaluate trajectories and maps against ground truth.", no_args_is_help=True
)
config_app = typer.Typer(help="Inspect and write configuration files.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")
app.add_typer(config_app, name="config")


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Chimera command line."""
