"""The runner's progress callback drawn as a rich progress bar on stderr."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from chimera.cli.app import console
from chimera.system.runner import Progress as RunProgress
from chimera.system.runner import ProgressCallback


@contextlib.contextmanager
def progress_bar(label: str, enabled: bool = True) -> Iterator[ProgressCallback | None]:
    """A callback for :func:`chimera.system.run_system` (None when ``enabled`` is false)."""
    if not enabled:
        yield None
        return
    columns = (
        TextColumn(f"[bold]{label}[/]"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"), TimeRemainingColumn(),
    )  # fmt: skip
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(label, total=None, info="")

        def update(p: RunProgress) -> None:
            bar.update(task, completed=p.done, total=p.total, info=p.info)

        yield update
