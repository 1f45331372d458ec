"""``chimera config dump|check``: write the defaults of every stage; validate a YAML file."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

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
    from chimera.config import commented_yaml
    from chimera.system.config import ChimeraConfig, save_config

    config = ChimeraConfig()
    if file is None:
        typer.echo(commented_yaml(config), nl=False)
    else:
        from chimera.io.atomic import check_output_file

        check_output_file(file)
        save_config(config, file)
        console.print(f"wrote {escape(str(file))}", highlight=False)


@config_app.command(epilog="Example: [bold]chimera config check my_config.yaml[/]")
def check(file: Path = typer.Argument(..., help="A YAML configuration to validate.")) -> None:
    """Validate a configuration file: every unknown key or bad value is named, one per line."""
    from chimera.system.config import load_config

    config = load_config(file)
    sections = ", ".join(type(config).model_fields) or "none"
    console.print(f"{escape(str(file))}: valid (sections: {sections})", highlight=False)
