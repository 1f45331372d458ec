"""Outputs never mixed or lost (issue 13, reproduction 5), for the commands on the one runner.

``vio``/``map`` write beside ``--output-dir`` and swap the folder in only on success; a folder
holding anything but a finished run is refused before any work unless ``--overwrite``; a failed
or interrupted run keeps its outputs in ``DIR.failed-*`` / ``DIR.interrupted-*`` and says so;
``run`` moves ``latest`` only to a complete run. A tiny synthetic room (2 s, quarter size, a
still start) gives a VIO that initializes; tests/tiny_euroc.py's random-noise frames one that
never does (a "failing" run).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from chimera.cli import main
from chimera.errors import DataError
from chimera.io.euroc import EurocDataset
from tiny_euroc import write_tiny_euroc

FILES_OF_A_VIO_RUN = {
    "config.yaml", "status.json", "timing.json",
    "trajectory.tum", "trajectory_frames.tum", "trajectory_imu.tum",
}  # fmt: skip


@pytest.fixture(scope="module")
def room(synthetic_room: Callable[..., Path]) -> Path:
    return synthetic_room(duration=2.0, seed=11, scale=0.25)


@pytest.fixture(scope="module")
def long_room(synthetic_room: Callable[..., Path]) -> Path:
    """Long enough (600 frames) that a SIGINT sent at the first checkpoint lands mid-run even
    on a fast machine, or when the test's own process is starved on a loaded one."""
    return synthetic_room(duration=30.0, seed=12, scale=0.25)


@pytest.fixture(scope="module")
def noise(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random-noise frames with depth and ground truth: ``vio`` fails, ``map`` works."""
    root = tmp_path_factory.mktemp("noise") / "noise"
    write_tiny_euroc(root, n_frames=6)
    return root


@pytest.fixture(scope="module")
def vio_a(room: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete ``chimera vio`` run on the room (copied by the tests that modify it)."""
    out = tmp_path_factory.mktemp("a") / "A"
    with pytest.raises(SystemExit) as e:
        main(["vio", str(room), "--output-dir", str(out), "--sequential", "--no-progress"])
    assert e.value.code in (0, None)
    return out


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """(exit code, stderr) of ``chimera ARGS`` in this process."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([*args, "--no-progress"] if args[0] != "demo" else list(args))
    return int(e.value.code or 0), capsys.readouterr().err


def _args(command: str, dataset: Path) -> list[str]:
    """The command line of ``command`` on ``dataset`` without an output folder."""
    return {
        "vio": ["vio", str(dataset)],
        "map": ["map", str(dataset), "--ground-truth-poses"],
        "run": ["run", str(dataset)],
        "demo": ["demo"],
    }[command]


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if a command reads its dataset, synthesizes one or starts the run."""
    monkeypatch.setattr(EurocDataset, "open", lambda *a, **k: pytest.fail("dataset was read"))
    monkeypatch.setattr("chimera.datasets.generate", lambda *a, **k: pytest.fail("synthesized"))
    monkeypatch.setattr("chimera.system.runner.run_system", lambda *a, **k: pytest.fail("ran"))


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _siblings(folder: Path, kind: str) -> list[Path]:
    return sorted(folder.parent.glob(f"{folder.name}.{kind}-*"))


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# -- never mixed ---------------------------------------------------------------------------------


def test_a_failing_rerun_leaves_the_complete_run_alone(
    vio_a: Path, room: Path, noise: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's reproduction: ``vio A -o X`` then a failing ``vio B -o X`` left A's
    trajectory beside B's status.json."""
    x = _copy(vio_a, tmp_path / "X")
    before = _snapshot(x)
    assert set(before) == FILES_OF_A_VIO_RUN
    code, err = _cli(capsys, "vio", str(noise), "--output-dir", str(x))
    assert code == 1
    assert "error: VIO never initialized" in err
    assert _snapshot(x) == before  # A whole, nothing of B
    (failed,) = _siblings(x, "failed")
    assert f"outputs written so far are kept in {failed}" in err
    b = json.loads((failed / "status.json").read_text())
    assert b["dataset"] == str(noise) and b["keyframes"] == 0
    assert not (failed / "trajectory.tum").exists()  # B never had a trajectory
    assert json.loads((x / "status.json").read_text())["dataset"] == str(room)
    assert not _siblings(x, "partial")


def test_a_successful_rerun_replaces_a_finished_run_whole(
    vio_a: Path, noise: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A finished run is Chimera's own: a rerun replaces it without --overwrite, and no file of
    the old run survives beside the new one."""
    x = _copy(vio_a, tmp_path / "X")
    code, err = _cli(capsys, "map", str(noise), "--ground-truth-poses", "--voxel-size", "0.1",
                     "--output-dir", str(x))  # fmt: skip
    assert code == 0, err
    names = set(os.listdir(x))
    assert "map_stats.json" in names and "trajectory.tum" not in names
    assert json.loads((x / "status.json").read_text())["stages"] == ["pose_source", "mapping"]
    assert not list(tmp_path.glob(".X.old-*")) and not _siblings(x, "partial")


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize("content", ["foreign", "unfinished"])
@pytest.mark.parametrize("command", ["vio", "map"])
def test_a_folder_not_holding_a_finished_run_is_refused_before_any_work(
    noise: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, content: str
) -> None:
    x = tmp_path / "X"
    x.mkdir()
    if content == "foreign":
        (x / "notes.txt").write_text("mine")
    else:  # an interrupted run is not a finished one
        (x / "status.json").write_text('{"finished": false, "interrupted": true}')
    before = _snapshot(x)
    code, err = _cli(capsys, *_args(command, noise), "--output-dir", str(x))
    assert code == 1
    line = _one_line(err)
    assert f"error: {x}: the output folder is not empty" in line and "--overwrite" in line
    assert _snapshot(x) == before and sorted(os.listdir(tmp_path)) == ["X"]


def test_overwrite_replaces_the_folder_only_once_the_run_succeeded(
    noise: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    x = tmp_path / "X"
    x.mkdir()
    (x / "notes.txt").write_text("mine")
    args = ("map", str(noise), "--ground-truth-poses", "--voxel-size", "0.1", "--output-dir",
            str(x), "--overwrite", "--sequential")  # fmt: skip
    frame = EurocDataset.frame

    def breaks_after_3(self: EurocDataset, k: int):
        if k >= 3:
            raise DataError("frame broken", self.root / "mav0" / "cam0" / "data.csv", k + 2)
        return frame(self, k)

    with monkeypatch.context() as m:
        m.setattr(EurocDataset, "frame", breaks_after_3)
        code, err = _cli(capsys, *args)
    assert code == 1 and "frame broken" in err
    assert _snapshot(x) == {"notes.txt": b"mine"}  # the old folder is untouched
    (failed,) = _siblings(x, "failed")
    assert f"kept in {failed}" in err
    status = json.loads((failed / "status.json").read_text())
    assert not status["finished"] and not status["interrupted"]
    assert status["frames_processed"] == 3

    code, err = _cli(capsys, *args)  # now the run succeeds: the old folder goes
    assert code == 0, err
    assert not (x / "notes.txt").exists() and (x / "semantic_mesh.ply").is_file()
    assert json.loads((x / "status.json").read_text())["frames_processed"] == 6
    assert not list(tmp_path.glob(".X.old-*")) and not _siblings(x, "partial")


def test_an_input_inside_the_output_folder_is_refused(
    vio_a: Path, noise: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``map --trajectory A/trajectory.tum -o A`` would replace the very file it reads."""
    code, err = _cli(capsys, "map", str(noise), "--trajectory", str(vio_a / "trajectory.tum"),
                     "--output-dir", str(vio_a))  # fmt: skip
    assert code == 1 and "holds the input" in _one_line(err)
    assert (vio_a / "trajectory.tum").is_file()


# -- early output-path checks --------------------------------------------------------------------


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize("command", ["vio", "map", "run", "demo"])
@pytest.mark.parametrize("where", ["file", "under_file"])
def test_an_output_path_that_cannot_be_a_folder_is_one_line(
    noise: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, where: str
) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    out = afile if where == "file" else afile / "sub"
    t0 = time.perf_counter()
    code, err = _cli(capsys, *_args(command, noise), "--output-dir", str(out))
    assert code == 1
    line = _one_line(err)
    assert "cannot write outputs" in line and "existing file" in line and str(afile) in line
    assert time.perf_counter() - t0 < 30  # nothing computed (generous: a loaded machine)
    assert afile.read_text() == "x" and sorted(os.listdir(tmp_path)) == ["afile"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@pytest.mark.parametrize("command", ["vio", "map", "run"])
def test_a_read_only_output_folder_is_one_line(
    noise: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    code, err = _cli(capsys, *_args(command, noise), "--output-dir", str(ro / "out"))
    assert code == 1 and "not writable" in _one_line(err)


@pytest.mark.usefixtures("no_work")
def test_run_refuses_a_latest_that_is_not_a_link_before_any_work(
    noise: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "runs" / "latest").mkdir(parents=True)
    code, err = _cli(capsys, "run", str(noise), "--output-dir", str(tmp_path / "runs"))
    assert code == 1 and "is not a symlink" in _one_line(err)
    assert os.listdir(tmp_path / "runs") == ["latest"]


# -- never lost ----------------------------------------------------------------------------------


def test_an_interrupted_rerun_keeps_the_complete_run_and_says_where_it_kept_its_own(
    vio_a: Path, long_room: Path, tmp_path: Path
) -> None:
    """Ctrl-C (SIGINT) into a rerun after its first checkpoint: the complete run stays whole,
    the interrupted one is kept apart with ``interrupted: true``, the line prints, exit 130."""
    x = _copy(vio_a, tmp_path / "X")
    before = _snapshot(x)
    cfg = tmp_path / "checkpoint_often.yaml"
    cfg.write_text("vio: {}\nsystem:\n  checkpoint_period_s: 0.001\n")
    env = {**os.environ, "COLUMNS": "400"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "chimera", "vio", str(long_room), "--output-dir", str(x), "--config",
         str(cfg), "--sequential", "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob("X.partial-*/status.json")):  # the first checkpoint
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert _snapshot(x) == before  # the complete run: untouched
    (kept,) = _siblings(x, "interrupted")
    assert f"interrupted: outputs written so far are kept in {kept}" in err
    assert "Traceback" not in err
    status = json.loads((kept / "status.json").read_text())
    assert status["interrupted"] and not status["finished"]
    assert 0 < status["frames_processed"] < status["frames_total"]
    assert not _siblings(x, "partial")


def test_run_moves_latest_only_to_a_complete_run(
    room: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = tmp_path / "runs"
    args = ("run", str(room), "--output-dir", str(runs), "--sequential")
    code, err = _cli(capsys, *args)
    assert code == 0, err
    good = (runs / "latest").resolve()
    assert json.loads((good / "status.json").read_text())["finished"]

    frame = EurocDataset.frame

    def stops_at_5(exc: BaseException):
        def read(self: EurocDataset, k: int):
            if k >= 5:
                raise exc
            return frame(self, k)

        return read

    monkeypatch.setattr(EurocDataset, "frame", stops_at_5(KeyboardInterrupt()))
    code, err = _cli(capsys, *args)
    assert code == 130
    (interrupted,) = (p for p in runs.iterdir() if p.name not in (good.name, "latest"))
    assert f"interrupted: outputs written so far are kept in {interrupted}" in err
    status = json.loads((interrupted / "status.json").read_text())
    assert status["interrupted"] and status["frames_processed"] == 5
    assert (runs / "latest").resolve() == good

    monkeypatch.setattr(EurocDataset, "frame", stops_at_5(DataError("frame broken", room)))
    code, err = _cli(capsys, *args)
    assert code == 1 and "frame broken" in err
    (failed,) = (p for p in runs.iterdir() if p.name not in (good.name, interrupted.name, "latest"))
    assert f"outputs written so far are kept in {failed}" in err
    assert not json.loads((failed / "status.json").read_text())["finished"]
    assert (runs / "latest").resolve() == good  # still the complete run
    assert len({good.name, interrupted.name, failed.name}) == 3  # never a folder reused
