"""One exception tree, so the CLI can turn every known failure into one actionable line."""

from __future__ import annotations

from pathlib import Path


class ChimeraError(Exception):
    """Base of every error Chimera raises on purpose."""


class DataError(ChimeraError):
    """Malformed or inconsistent input data; the message names the file (and line)."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{message}")


class ConfigError(ChimeraError):
    """Invalid configuration (unknown key, wrong type, bad value)."""


class SolverError(ChimeraError):
    """An optimizer or estimator could not produce a result."""


class MissingDependencyError(ChimeraError, ImportError):
    """An optional extra is needed; the message carries the exact install command."""

    def __init__(self, package: str, extra: str):
        super().__init__(
            f"this feature needs the optional package '{package}': "
            f"pip install 'chimera-slam[{extra}]'  (or: pip install {package})"
        )
