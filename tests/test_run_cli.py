"""``chimera run`` as a user types it: errors are one line with a non-zero exit; the slow test
runs a short synthetic sequence with ``--save-rrd`` and checks the recording with rerun."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from chimera.cli import main


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    with pytest.raises(SystemExit) as e:
        main(["run", *args])
    return int(e.value.code or 0), capsys.readouterr().err


def test_config_typo_fails_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("mapping:\n  voxel_sise: 0.1\n")
    code, err = _run(
        capsys,
        str(tmp_path / "nowhere"),
        "--config",
        str(bad),
        "--output-dir",
        str(tmp_path / "runs"),
    )
    assert code == 1
    assert "mapping.voxel_sise: unknown key" in err
    assert not (tmp_path / "runs").exists()


def test_missing_dataset_is_one_actionable_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = _run(capsys, str(tmp_path / "nowhere"), "--output-dir", str(tmp_path / "runs"))
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error:" in lines[0] and "nowhere" in lines[0]
    assert "Traceback" not in err


@pytest.mark.slow
def test_run_cli_writes_latest_and_a_valid_recording(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from chimera.datasets import generate

    data = tmp_path / "room"
    generate(data, scene="room", duration=3.0, seed=2, scale=0.5)
    rrd = tmp_path / "run.rrd"
    out = tmp_path / "runs"
    r = subprocess.run(
        [sys.executable, "-m", "chimera", "run", str(data), "--output-dir", str(out),
         "--save-rrd", str(rrd), "--no-progress"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    latest = out / "latest"
    assert latest.is_symlink()
    assert (
        f"outputs in {latest.resolve()}" in r.stderr.replace("\n", "") or "outputs in" in r.stderr
    )
    assert json.loads((latest / "status.json").read_text())["finished"]
    assert (latest / "metrics.json").is_file()
    assert rrd.is_file() and rrd.stat().st_size > 10_000
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(rerun).exists():
        pytest.skip("the rerun CLI is not installed")
    v = subprocess.run(
        [rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=300
    )
    assert v.returncode == 0, v.stdout + v.stderr
