"""Command-line entry point: ``chimera <command>``.

Known errors (:class:`chimera.errors.ChimeraError`) become one red line per problem and exit
code 1, never a traceback, followed by where the outputs written so far were kept (a note the
runner's commands attach). Ctrl-C during ``vio``, ``map``, ``run`` or ``demo`` prints
"interrupted: outputs written so far are kept in FOLDER" and exits with 130; Typer turns a bare
``KeyboardInterrupt`` into a silent exit, so those commands raise
:class:`~chimera.system.output_folder.RunInterrupted` instead.
"""

from __future__ import annotations

import sys

from rich.markup import escape

from chimera.cli import commands  # noqa: F401  (registers every command on the app)
from chimera.cli.app import app, console
from chimera.errors import ChimeraError
from chimera.system.output_folder import RunInterrupted


def main(argv: list[str] | None = None) -> None:
    try:
        app(args=argv, prog_name="chimera")
    except ChimeraError as e:
        for line in str(e).splitlines() or [type(e).__name__]:
            console.print(f"[bold red]error:[/] {escape(line)}", highlight=False, soft_wrap=True)
        for note in getattr(e, "__notes__", []):
            console.print(escape(note), highlight=False, soft_wrap=True)
        sys.exit(1)
    except RunInterrupted as e:
        console.print(escape(str(e)), highlight=False, soft_wrap=True)
        sys.exit(130)
