import subprocess
import sys

import typer

from chimera import __version__
from chimera.cli.app import EXAMPLES, app


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "chimera", *args], capture_output=True, text=True, timeout=120
    )


def test_version() -> None:
    r = run_cli("--version")
    assert r.returncode == 0
    assert r.stdout.strip() == f"chimera {__version__}"


def test_help_lists_every_command_with_a_worked_example() -> None:
    r = run_cli("--help")
    assert r.returncode == 0
    names = list(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
    assert {"info", "synth", "vio", "run", "map", "pgo", "register", "demo", "eval"} <= set(names)
    for name in names:
        assert name in r.stdout
        assert f"chimera {name} " in EXAMPLES or f"chimera {name}  " in EXAMPLES


def test_unknown_command_fails() -> None:
    r = run_cli("no-such-command")
    assert r.returncode != 0
