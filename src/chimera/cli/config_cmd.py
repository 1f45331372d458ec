"""``chimera config dump|check``: write the defaults of every stage; validate a YAML file."""

from __future__ import annotations

from pathlib import Path

import typer

from chimera.cli.app import config_app, console


@config_app.command(
    epilog="Example: [bold]chimera config dump my_config.yaml[/]  then edit it and pass it to "
    "[bold]chimera run --config my_config.yaml[/]",
)
def dump(
    file: Path | None = typer.Argument(
        None, help="Where to write the YAML; printed to stdout when omitted."
    ),
) -> None:
    """Write the default configuration of every stage as YAML."""
    from chimera.pipeline_config import (
        commented_yaml,
        default_pipeline_config,
        missing_sections,
        save_pipeline_config,
    )

    config = default_pipeline_config()
    if file is None:
        typer.echo(commented_yaml(config), nl=False)
    else:
        save_pipeline_config(config, file)
        console.print(f"wrote {file}")
    missing = missing_sections()
    if missing:
        console.print(f"note: not available yet, so not included: {', '.join(missing)}")


@config_app.command(epilog="Example: [bold]chimera config check my_config.yaml[/]")
def check(file: Path = typer.Argument(..., help="A YAML configuration to validate.")) -> None:
    """Validate a configuration file: every unknown key or bad value is named, one per line."""
    from chimera.pipeline_config import load_pipeline_config

    config = load_pipeline_config(file)
    sections = ", ".join(type(config).model_fields) or "none"
    console.print(f"{file}: valid (sections: {sections})")
