"""``chimera run --no-eval``: no metrics, the report still written (saying so), and the output
lags and skip counters in timing.json / status.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chimera.cli import main
from chimera.datasets import generate


def test_no_eval_skips_metrics_and_writes_the_report(tmp_path: Path) -> None:
    data = tmp_path / "room"
    generate(data, scene="room", duration=3.0, seed=11, scale=0.25)
    out = tmp_path / "runs"
    with pytest.raises(SystemExit) as e:
        main(["run", str(data), "--output-dir", str(out), "--sequential", "--no-eval",
              "--no-progress"])  # fmt: skip
    assert e.value.code in (0, None)
    run = out / "latest"
    assert not (run / "metrics.json").exists()
    report = (run / "report.md").read_text()
    assert "skipped (--no-eval)" in report
    timing = json.loads((run / "timing.json").read_text())
    lag = timing["output_lag_s"]["frame_state"]
    assert lag["count"] == timing["output_counts"]["frame_state"] == 61  # 3 s at 20 Hz
    # a sequential run is never behind its own frames by more than the run's wall time
    assert -timing["sequence_duration_s"] <= lag["median_s"] <= timing["total_wall_s"]
    status = json.loads((run / "status.json").read_text())
    assert status["loop_closure"]["skipped_keyframes"] == 0  # sequential: nothing deferred
    assert status["mapping"]["skipped_behind"] == 0
