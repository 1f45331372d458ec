"""Command-line entry point: ``chimera <command>``.

Known errors (:class:`chimera.errors.ChimeraError`) become one red line per problem and exit
code 1, never a traceback; Ctrl-C ends the run after the commands' own ``finally`` blocks have
closed their files, keeping every output already written.
"""

from __future__ import annotations

import sys

from rich.markup import escape

from chimera.cli import commands  # noqa: F401  (registers every command on the app)
from chimera.cli.app import app, console
from chimera.errors import ChimeraError


def main(argv: list[str] | None = None) -> None:
    try:
        app(args=argv, prog_name="chimera")
    except ChimeraError as e:
        for line in str(e).splitlines() or [type(e).__name__]:
            console.print(f"[bold red]error:[/] {escape(line)}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        console.print("interrupted: outputs written so far are kept")
        sys.exit(130)
