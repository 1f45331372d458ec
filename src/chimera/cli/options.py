"""Option and argument declarations shared by the commands, so that one option means (and is
explained) the same everywhere. Parameters are declared ``name: Alias = default``; the factories
take the help text where its meaning depends on the command."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

OVERWRITE_HELP = (
    "Replace an --output-dir holding other files than a finished run (only once this run has "
    "succeeded)."
)

#: ``--output-dir`` of the commands that stage their outputs (``system.output_folder``)
StagedOutputDirOpt = Annotated[
    Path,
    typer.Option(
        "--output-dir",
        help="Where outputs go; written beside it and moved in only when the run succeeded.",
    ),
]
DatasetArg = Annotated[
    Path, typer.Argument(help="EuRoC-format dataset root (the folder holding mav0/).")
]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help=OVERWRITE_HELP)]
ProgressOpt = Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")]
ScaleOpt = Annotated[bool, typer.Option("--scale", help="Also estimate a scale factor s.")]


def output_dir_option(help: str, *, short: bool = False) -> Any:
    """``--output-dir`` (and ``-o`` where the command has always accepted it)."""
    names = ("--output-dir", "-o") if short else ("--output-dir",)
    return typer.Option(*names, help=help)


def config_option(help: str) -> Any:
    return typer.Option("--config", help=help)


def sequential_option(help: str) -> Any:
    return typer.Option("--sequential", help=help)


def output_option(help: str) -> Any:
    """``--output``: the one result file of a command."""
    return typer.Option("--output", help=help)


def noise_bound_option(help: str) -> Any:
    return typer.Option("--noise-bound", metavar="M", help=help)


def ply_argument(metavar: str, help: str) -> Any:
    return typer.Argument(metavar=metavar, help=help)
