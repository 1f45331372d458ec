"""``chimera vio`` runs OpenCV on the calling thread only when its stages run in threads (the
stage threads and the backend process already keep the cores busy), and leaves OpenCV's
default to a sequential run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import pytest

from chimera.cli import main
from chimera.cli.vio_cmd import OPENCV_THREADS_THREADED
from chimera.errors import DataError
from tiny_euroc import write_tiny_euroc


@pytest.mark.parametrize("sequential", [False, True])
def test_opencv_threads_during_the_run(
    sequential: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "tiny"
    write_tiny_euroc(root, n_frames=3)
    seen: list[int] = []

    def fake_run(*a: Any, **k: Any) -> None:
        seen.append(cv2.getNumThreads())
        raise DataError("stop here: only the settings of the run are under test")

    monkeypatch.setattr("chimera.system.runner.run_system", fake_run)
    default = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        args = ["vio", str(root), "--output-dir", str(tmp_path / "out"), "--no-progress"]
        with pytest.raises(SystemExit):
            main(args + (["--sequential"] if sequential else []))
    finally:
        cv2.setNumThreads(default)
    assert seen == [2 if sequential else OPENCV_THREADS_THREADED]
