"""Output folders that are never mixed or lost.

``chimera vio`` and ``chimera map`` write into a fresh folder beside ``--output-dir``
(``DIR.partial-<pid>``) and rename it into place only once the command succeeded, so ``DIR`` is
always one whole run: never files of two runs side by side. A folder holding anything but a
finished Chimera run is refused before any work unless ``--overwrite``; even then the old folder
goes only after the new run succeeded. A run that fails or is interrupted keeps what it wrote in
a folder of its own (``DIR.failed-<time>``, ``DIR.interrupted-<time>``) and says so.

``chimera run`` and ``chimera demo`` write a new timestamped folder per run
(:mod:`chimera.system.run_folder`); the same failure handling applies to it, and ``latest``
moves only to a run that completed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from chimera.errors import ChimeraError, DataError

#: What a failed or interrupted command prints (after the error line, or after "interrupted:").
KEPT = "outputs written so far are kept in {}"


class RunInterrupted(Exception):
    """Ctrl-C stopped a run; ``kept`` holds what it wrote (None: nothing yet).

    Not a ``KeyboardInterrupt``: Typer turns those into a silent exit, and the command line
    must say where the outputs went (``chimera.cli.main`` prints it, exit code 130).
    """

    def __init__(self, kept: Path | None):
        self.kept = kept
        super().__init__(
            "interrupted: " + (KEPT.format(kept) if kept is not None else "no output written yet")
        )


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold Ctrl-C while the last outputs are written or folders renamed (a second press must
    not leave half a swap); a press in the meantime is raised once the block is done."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pressed: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
    if pressed:
        raise KeyboardInterrupt


def keep_on_failure(keep: Callable[[bool], Path | None]) -> contextlib.AbstractContextManager[None]:
    """Run a block; if it fails, ``keep(interrupted)`` puts its outputs aside and names where.

    Ctrl-C becomes :class:`RunInterrupted`; any other error gets a note naming the folder (the
    command line prints it under the error line).
    """

    @contextlib.contextmanager
    def guard() -> Iterator[None]:
        try:
            yield
        except KeyboardInterrupt:
            with deferred_interrupts():
                kept = keep(True)
            raise RunInterrupted(kept) from None
        except Exception as e:
            with deferred_interrupts():
                kept = keep(False)
            if kept is not None:
                e.add_note(KEPT.format(kept))
            raise

    return guard()


def started(folder: Path) -> bool:
    """Whether a run wrote anything worth keeping (the runner writes status.json from the
    first checkpoint on, and on any failure once it has begun)."""
    return (folder / "status.json").is_file()


def finished_run(folder: Path) -> bool:
    """Whether ``folder`` holds a run a Chimera command completed (its status.json says so)."""
    from chimera.io.safe_open import read_text  # (the CLI entry point imports this module)

    try:
        doc: Any = json.loads(read_text(folder / "status.json"))
    except (ChimeraError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("finished") is True and doc.get("interrupted") is False


def stamp() -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime())


def move_aside(folder: Path, target: Path, suffix: str) -> Path:
    """Rename ``folder`` to a new ``<target>.<suffix>`` (``-2``, ``-3``... if taken)."""
    for n in range(1, 1000):
        dest = target.with_name(f"{target.name}.{suffix}" + (f"-{n}" if n > 1 else ""))
        if not os.path.lexists(dest):
            os.rename(folder, dest)
            return dest
    raise DataError(f"too many folders named {target.name}.{suffix}-N", target.parent)


class OutputFolder:
    """``--output-dir`` of ``vio``/``map``: checked now, written beside it, swapped in at the end.

    The constructor does every check (before any computation) and touches nothing; ``inputs``
    (the dataset, a trajectory, a config) must not lie inside the folder the run replaces.
    """

    def __init__(
        self, path: str | Path, overwrite: bool = False, inputs: Iterable[Path | None] = ()
    ):
        from chimera.io.atomic import check_output_dir

        self.path = Path(path)
        check_output_dir(self.path)
        # the run is written beside the folder and renamed: its parent must be writable too
        check_output_dir(self.path.absolute().parent)
        # absolute, so that ``.`` has a name and a parent; a symlink: swap the folder it names
        target = Path(os.path.abspath(self.path))
        self.target = target.resolve() if target.is_symlink() else target
        for p in inputs:
            if p is not None and self.target.resolve() in (p.resolve(), *p.resolve().parents):
                raise DataError(
                    f"the output folder holds the input {p}, which the new outputs would replace: "
                    "choose another --output-dir",
                    self.path,
                )
        try:
            empty = not self.target.is_dir() or not any(self.target.iterdir())
        except OSError as e:
            raise DataError(f"cannot list the output folder: {e.strerror}", self.path) from None
        if not empty and not overwrite and not finished_run(self.target):
            raise DataError(
                "the output folder is not empty and holds no finished Chimera run: pass "
                "--overwrite to replace it (only once the new run has succeeded), or choose "
                "another --output-dir",
                self.path,
            )

    @contextlib.contextmanager
    def staged(self) -> Iterator[Path]:
        """Yield a fresh folder to write into; on success it becomes ``path``, on failure it is
        kept as ``path.failed-<time>`` / ``path.interrupted-<time>`` (or removed if empty)."""
        work = self._fresh()
        with keep_on_failure(lambda interrupted: self._keep(work, interrupted)):
            yield work
        with deferred_interrupts():
            self._swap_in(work)

    def _fresh(self) -> Path:
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            for n in range(1, 1000):
                name = f"{self.target.name}.partial-{os.getpid()}" + (f"-{n}" if n > 1 else "")
                work = parent / name
                try:
                    work.mkdir()
                    return work
                except FileExistsError:
                    continue
        except OSError as e:
            raise DataError(f"cannot create a folder beside it: {e.strerror}", self.path) from None
        raise DataError("too many unfinished runs beside it (*.partial-*)", self.path)

    def _keep(self, work: Path, interrupted: bool) -> Path | None:
        if not started(work):
            shutil.rmtree(work, ignore_errors=True)
            return None
        what = "interrupted" if interrupted else "failed"
        try:
            return move_aside(work, self.target, f"{what}-{stamp()}")
        except (OSError, ChimeraError):
            return work

    def _swap_in(self, work: Path) -> None:
        """``work`` becomes the target; an old target is renamed away first, deleted last."""
        target = self.target
        try:
            if not os.path.lexists(target) or (target.is_dir() and not any(target.iterdir())):
                os.replace(work, target)
                return
            old = move_aside(target, target.with_name(f".{target.name}"), f"old-{os.getpid()}")
            try:
                os.rename(work, target)
            except OSError:
                os.rename(old, target)
                raise
        except OSError as e:
            raise DataError(
                f"cannot move the finished outputs into place ({e.strerror}); they are in {work}",
                self.path,
            ) from None
        shutil.rmtree(old, ignore_errors=True)
