"""``chimera info``: summarize an EuRoC-format dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from chimera.cli.app import app


@app.command(
    epilog="Example: [bold]chimera info data/V1_01_easy --json[/]",
)
def info(
    dataset: Path = typer.Argument(..., help="EuRoC dataset root (the folder holding mav0/)."),
    json_out: bool = typer.Option(False, "--json", help="Print machine-readable JSON."),
) -> None:
    """Summarize a dataset: frames, IMU samples, duration, ground truth, and every problem found."""
    raise NotImplementedError
