"""``chimera batch`` without Ray (``--no-ray`` process pool): suite checks, job ids, results,
failures, ``--resume`` and a killed worker. The Ray executor is tested in test_batch_ray.py."""

from __future__ import annotations

import csv
import json
import sys
import threading
from pathlib import Path

import pytest

import batch_helpers
from batch_helpers import VIO_GRID, pose_graphs, results, tiny_sequence, write_suite
from chimera.batch import expand_jobs, load_suite, run_batch, run_job
from chimera.batch.suite import resolve_datasets
from chimera.cli import main
from chimera.errors import ConfigError


def cli(argv: list[str]) -> int:
    try:
        main(argv)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


@pytest.fixture(scope="module")
def graphs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return pose_graphs(tmp_path_factory.mktemp("graphs"))


@pytest.mark.parametrize(
    ("command", "grid", "needle"),
    [
        ("vio", {"vio.frontend.max_featurez": [100]}, "vio.frontend.max_featurez: unknown key"),
        ("vio", {"vio.frontend.max_features": [100, -5]}, "vio.frontend.max_features"),
        (
            "vio",
            {"loop_closure.orb_features": [500]},
            "chimera vio reads vio, mesher, system, not 'loop_closure'",
        ),
        ("pgo", {"--solverr": ["sesync"]}, "chimera pgo has no option --solverr"),
        ("pgo", {"vio.frontend.max_features": [1]}, "chimera pgo reads no config file"),
    ],
)
def test_bad_grid_fails_before_any_job(tmp_path, graphs, capsys, command, grid, needle):
    suite = write_suite(
        tmp_path / "SUITE.yaml", command=command, datasets=[str(graphs[0])], grid=grid
    )
    out = tmp_path / "out"
    assert cli(["batch", str(suite), "--output-dir", str(out), "--no-ray"]) == 1
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert str(suite) in lines[0] and needle in lines[0], lines[0]
    assert "Traceback" not in err
    assert not (out / "jobs").exists()


def test_job_ids_are_stable_and_distinct(tmp_path, graphs):
    suite_path = write_suite(
        tmp_path / "s.yaml",
        command="pgo",
        datasets=[str(g) for g in graphs],
        grid={"--solver": ["sesync", "gtsam-lm"], "pgo.robust": ["none", "pcm"]},
        repeat=2,
    )
    suite = load_suite(suite_path)
    jobs = expand_jobs(suite, resolve_datasets(suite, suite_path, tmp_path))
    assert len(jobs) == 2 * 4 * 2
    assert len({j.job_id for j in jobs}) == len(jobs)
    again = expand_jobs(suite, resolve_datasets(suite, suite_path, tmp_path))
    assert [j.job_id for j in again] == [j.job_id for j in jobs]
    assert {j.repeat for j in jobs} == {0, 1}
    with pytest.raises(ConfigError, match=r"grid key 'pgo\.robust' has no values"):
        load_suite(
            write_suite(tmp_path / "e.yaml", command="pgo", datasets=["x"], grid={"pgo.robust": []})
        )


def test_pool_summary_matches_single_runs(tmp_path, graphs):
    """2 graphs × 2 solvers through the pool equal four hand-run `chimera pgo` commands."""
    solvers = ["sesync", "gtsam-lm"]
    suite = write_suite(
        tmp_path / "s.yaml",
        command="pgo",
        datasets=[str(g) for g in graphs],
        grid={"--solver": solvers},
        evaluate=["loops"],
    )
    out = tmp_path / "out"
    outcome = run_batch(suite, out, workers=2, use_ray=False)
    assert len(outcome.jobs) == 4 and not outcome.failed
    with open(out / "summary.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4
    for row in table:
        g = next(p for p in graphs if p.stem == row["dataset"])
        report = tmp_path / f"{row['dataset']}_{row['--solver']}.json"
        assert cli(["pgo", str(g), "--solver", row["--solver"], "--report", str(report)]) == 0
        single = json.loads(report.read_text())
        assert float(row["objective"]) == single["objective"]  # full precision, same code path
        assert int(row["loops_accepted"]) == len(single["loop_closures"])
        assert row["status"] == "ok" and float(row["wall_s"]) > 0 and float(row["peak_rss_mb"]) > 50
    md = (out / "summary.md").read_text()
    assert md.count("| ok |") == 4
    assert (out / "plots" / "objective.png").stat().st_size > 1000
    index = json.loads((out / "batch.json").read_text())
    assert {v["status"] for v in index.values()} == {"ok"}


def test_failing_job_is_recorded_and_strict_exits_nonzero(tmp_path, graphs, capsys):
    bad = tmp_path / "broken.g2o"
    bad.write_text("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 1 oops\n")
    suite = write_suite(tmp_path / "s.yaml", command="pgo", datasets=[str(graphs[0]), str(bad)])
    out = tmp_path / "out"
    assert cli(["batch", str(suite), "--output-dir", str(out), "--no-ray", "--no-progress"]) == 0
    res = {r["dataset"]: r for r in results(out).values()}
    assert res["sphere0"]["status"] == "ok"
    assert res["broken"]["status"] == "failed" and res["broken"]["exit_code"] == 1
    assert "broken.g2o" in res["broken"]["error"]
    assert "job" in capsys.readouterr().err
    with open(out / "summary.csv") as f:
        rows = {r["dataset"]: r for r in csv.DictReader(f)}
    assert rows["broken"]["status"] == "failed" and "broken.g2o" in rows["broken"]["error"]
    ok_attempt = (out / "jobs" / res["sphere0"]["job_id"] / "attempt.json").read_text()
    argv = ["batch", str(suite), "--output-dir", str(out), "--no-ray", "--strict", "--resume"]
    assert cli(argv) == 1
    # --resume re-ran only the failed job
    assert (out / "jobs" / res["sphere0"]["job_id"] / "attempt.json").read_text() == ok_attempt


def test_resume_reruns_nothing(tmp_path, graphs):
    suite = write_suite(
        tmp_path / "s.yaml",
        command="pgo",
        datasets=[str(g) for g in graphs],
        grid={"pgo.robust": ["none", "pcm"]},
    )
    out = tmp_path / "out"
    first = run_batch(suite, out, workers=2, use_ray=False)
    before = {p: p.read_bytes() for p in out.glob("jobs/*/*.json")}
    again = run_batch(suite, out, use_ray=False, resume=True)
    assert again.skipped == 4 and again.results == first.results
    assert {p: p.read_bytes() for p in out.glob("jobs/*/*.json")} == before
    victim = first.jobs[2].job_id
    (out / "jobs" / victim / "result.json").unlink()
    third = run_batch(suite, out, use_ray=False, resume=True)
    assert third.skipped == 3
    assert json.loads((out / "jobs" / victim / "result.json").read_text())["status"] == "ok"


def test_missing_ray_gives_one_line_hint(tmp_path, graphs, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError
    suite = write_suite(tmp_path / "s.yaml", command="pgo", datasets=[str(graphs[0])])
    assert cli(["batch", str(suite), "--output-dir", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "pip install 'chimera-slam[batch]'" in err and "--no-ray" in err


def test_pool_worker_killed_mid_job_is_retried(tmp_path):
    data = tiny_sequence(tmp_path / "room")
    suite = batch_helpers.retry_suite(tmp_path / "s.yaml", data, max_retries=1)
    out = tmp_path / "out"
    stop, killed = threading.Event(), []

    def watch() -> None:
        pid = batch_helpers.kill_first_attempt(out / "jobs", lambda: not stop.is_set())
        if pid is not None:
            killed.append(pid)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        outcome = run_batch(suite, out, workers=1, use_ray=False)
    finally:
        stop.set()
        watcher.join()
    assert len(killed) == 1
    assert not outcome.failed
    attempts = sorted(r["attempts"] for r in outcome.results.values())
    assert attempts == [1, 2]
    with open(out / "summary.csv") as f:
        table = list(csv.DictReader(f))
    assert [r["status"] for r in table] == ["ok", "ok"]
    assert all(0 < float(r["ate_rmse_m"]) < 0.05 for r in table)


@pytest.mark.slow
def test_run_grid_matches_sequential_single_runs(tmp_path):
    """2 × 2 grid of `chimera run` jobs (system.sequential: true) = four `chimera run
    --sequential` commands: same trajectories and metrics.json, to the bit."""
    data = tiny_sequence(tmp_path / "room")
    suite = write_suite(
        tmp_path / "s.yaml",
        command="run",
        datasets=[str(data)],
        grid={"system.sequential": [True], **VIO_GRID},
    )
    out = tmp_path / "out"
    outcome = run_batch(suite, out, workers=2, use_ray=False)
    assert len(outcome.jobs) == 4 and not outcome.failed
    for job in outcome.jobs:
        single = tmp_path / f"single_{job.job_id}"
        single.mkdir()
        _, feats, lag = job.overrides.values()
        cfg = single / "config.yaml"
        cfg.write_text(
            f"vio:\n  frontend:\n    max_features: {feats}\n  backend:\n    lag_keyframes: {lag}\n"
        )
        argv = ["run", str(data), "--output-dir", str(single), "--config", str(cfg)]
        assert cli([*argv, "--sequential", "--no-progress"]) == 0
        ours, theirs = out / "jobs" / job.job_id / "latest", single / "latest"
        for name in ("trajectory.tum", "trajectory_pgo.tum"):
            assert (ours / name).read_bytes() == (theirs / name).read_bytes()
        expected = json.loads((theirs / "metrics.json").read_text())
        m = outcome.results[job.job_id]["metrics"]
        assert m["pgo_ate_rmse_m"] == expected["pgo"]["ate"]["rmse"]
        assert m["map_accuracy_rmse"] == expected["map"]["accuracy_rmse"]
        assert m["loops_accepted"] == expected["loop_closure"]["accepted"]


def test_bad_option_value_gives_the_job_one_error_line(tmp_path, graphs):
    """A usage error inside a job (click's boxed message) becomes its one error line."""
    suite_path = write_suite(
        tmp_path / "s.yaml", command="pgo", datasets=[str(graphs[0])], grid={"--init": ["bogus"]}
    )
    suite = load_suite(suite_path)
    (job,) = expand_jobs(suite, resolve_datasets(suite, suite_path, tmp_path))
    result = run_job(job, str(tmp_path / "out"))
    assert result["status"] == "failed" and result["exit_code"] == 2
    assert result["error"].startswith("error: Invalid value for '--init'"), result["error"]
    assert "bogus" in result["error"]
    assert (
        json.loads((tmp_path / "out" / "jobs" / job.job_id / "result.json").read_text()) == result
    )
