import subprocess
import sys

from chimera import __version__


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "chimera", *args], capture_output=True, text=True, timeout=120
    )


def test_version() -> None:
    r = run_cli("--version")
    assert r.returncode == 0
    assert r.stdout.strip() == f"chimera {__version__}"


def test_help_lists_commands() -> None:
    r = run_cli("--help")
    assert r.returncode == 0
    assert "info" in r.stdout
