"""The batch driver: suite → jobs → executor → per-job results → summary.

``batch.json`` records every job's status, attempts and folder as the batch goes, so a user can
watch a long batch (and ``--resume`` one that was killed) without the driver's console.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chimera.batch.executors import LocalExecutor, RayExecutor
from chimera.batch.jobs import Job, expand_jobs, read_result
from chimera.batch.suite import JOB_CPUS, Suite, load_suite, resolve_datasets
from chimera.batch.summary import write_summary
from chimera.io.atomic import atomic_write_json


@dataclass
class BatchOutcome:
    suite: Suite
    jobs: list[Job]
    results: dict[str, dict[str, Any]]
    skipped: int  # complete results found by --resume
    wall_s: float

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.results.values() if r.get("status") != "ok"]


def default_workers(command: str) -> int:
    import os

    return max(1, (os.cpu_count() or 1) // JOB_CPUS[command])


@dataclass
class BatchPlan:
    suite: Suite
    out: Path
    jobs: list[Job]
    results: dict[str, dict[str, Any]]  # complete results found by --resume
    todo: list[Job]


def plan_batch(
    suite_path: str | Path,
    out_dir: str | Path,
    resume: bool = False,
    notify: Callable[[str], None] | None = None,
) -> BatchPlan:
    """Validate SUITE.yaml, generate its synthetic datasets, list the jobs still to run."""
    suite_path, out = Path(suite_path), Path(out_dir)
    suite = load_suite(suite_path)
    out.mkdir(parents=True, exist_ok=True)
    jobs = expand_jobs(suite, resolve_datasets(suite, suite_path, out, notify))
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        r = read_result(out / "jobs" / job.job_id) if resume else None
        if r is not None and r.get("status") == "ok":
            results[job.job_id] = r
        else:
            todo.append(job)
    return BatchPlan(suite, out, jobs, results, todo)


def run_batch(
    suite_path: str | Path | BatchPlan,
    out_dir: str | Path | None = None,
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    use_ray: bool = True,
    resume: bool = False,
    on_result: Callable[[Job, dict[str, Any]], None] | None = None,
) -> BatchOutcome:
    """Run every job of SUITE.yaml not already complete (with ``resume``); write the summary."""
    t0 = time.perf_counter()
    if isinstance(suite_path, BatchPlan):
        plan = suite_path
    else:
        assert out_dir is not None
        plan = plan_batch(suite_path, out_dir, resume)
    suite, out, jobs, todo = plan.suite, plan.out, plan.jobs, plan.todo
    results = dict(plan.results)
    skipped = len(results)
    _write_index(out, jobs, results)

    def done(job: Job, result: dict[str, Any]) -> None:
        results[job.job_id] = result
        _write_index(out, jobs, results)
        if on_result is not None:
            on_result(job, result)

    for job in todo:  # a fresh start: attempts count this batch's retries only
        shutil.rmtree(out / "jobs" / job.job_id, ignore_errors=True)
    if todo:
        cpus = JOB_CPUS[suite.command]
        n = workers or (len(todo) if ray_address else default_workers(suite.command))
        n = min(n, len(todo))
        with _executor(use_ray, n, cpus, ray_address) as ex:
            ex.run(todo, str(out.resolve()), suite.max_retries, done)
    write_summary(out, suite.command, jobs, results)
    return BatchOutcome(suite, jobs, results, skipped, time.perf_counter() - t0)


@contextlib.contextmanager
def _executor(
    use_ray: bool, workers: int, cpus: int, address: str | None
) -> Iterator[RayExecutor | LocalExecutor]:
    ex: RayExecutor | LocalExecutor
    ex = RayExecutor(workers, cpus, address) if use_ray else LocalExecutor(workers, cpus)
    with ex:
        yield ex


def _write_index(out: Path, jobs: list[Job], results: dict[str, dict[str, Any]]) -> None:
    index = {
        job.job_id: {
            "dataset": job.dataset_name,
            "overrides": job.overrides,
            "repeat": job.repeat,
            "status": results.get(job.job_id, {}).get("status", "pending"),
            "attempts": results.get(job.job_id, {}).get("attempts", 0),
            "path": f"jobs/{job.job_id}",
        }
        for job in jobs
    }
    atomic_write_json(out / "batch.json", index)
