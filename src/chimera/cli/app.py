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


app = typer.Typer(
    name="chimera",
    help="Metric-semantic visual-inertial SLAM: stereo VIO, mesh, robust loop closures, "
    "certifiable pose-graph optimization and semantic mapping.",
    rich_markup_mode="rich",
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
