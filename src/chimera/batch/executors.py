"""Where jobs run: Ray tasks (local instance or a cluster) or a local process pool.

Both keep at most ``workers`` jobs in flight, hand each finished result to ``on_result`` as it
arrives (for the progress bar) and retry a job whose worker process died, up to ``max_retries``
times; an application error is never retried (it would fail again) but recorded by the job.
Results stay out of Ray's object store beyond a small dict: the job writes its files itself.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from chimera.batch.jobs import Job, failed_result, read_result, run_job
from chimera.errors import ChimeraError, ConfigError, MissingDependencyError

OnResult = Callable[[Job, dict[str, Any]], None]
WAIT_S = 0.5  # how often the driver wakes up while jobs run


def thread_env(cpus: int) -> dict[str, str]:
    """Cap each job's numeric thread pools at its CPU reservation (numba uses every core else)."""
    n = str(cpus)
    return {"NUMBA_NUM_THREADS": n, "OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n}


class RayNotInstalled(MissingDependencyError):
    def __init__(self) -> None:
        ChimeraError.__init__(
            self,
            "chimera batch runs its jobs on Ray, which is not installed: "
            "pip install 'chimera-slam[batch]', or run them in a local process pool "
            "with --no-ray",
        )


def require_ray() -> Any:
    """The ``ray`` module, or a one-line error saying how to get it (or do without)."""
    try:
        import ray
    except ImportError:
        raise RayNotInstalled() from None
    return ray


class RayExecutor:
    """Ray tasks with ``num_cpus`` declared; ``address`` None starts a private local instance."""

    def __init__(self, workers: int, cpus_per_job: int, address: str | None = None) -> None:
        self.ray = require_ray()
        self.workers, self.cpus, self.address = workers, cpus_per_job, address

    def __enter__(self) -> RayExecutor:
        # no usage reporting (it dials out), no dashboard, worker logs stay in Ray's session dir
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": "ERROR",
            "runtime_env": {"env_vars": thread_env(self.cpus)},
        }
        try:
            if self.address is None:
                self.ray.init(address="local", num_cpus=self.workers * self.cpus, **kwargs)
            else:
                self.ray.init(address=self.address, **kwargs)
        except (ConnectionError, ValueError, RuntimeError) as e:
            where = self.address or "a local instance"
            raise ConfigError(f"cannot start Ray ({where}): {str(e).splitlines()[0]}") from None
        return self

    def __exit__(self, *exc: object) -> None:
        self.ray.shutdown()

    def run(self, jobs: Sequence[Job], out_dir: str, max_retries: int, on_result: OnResult) -> None:
        ray = self.ray
        task = ray.remote(num_cpus=self.cpus, max_retries=max_retries)(run_job)
        queue = list(reversed(jobs))
        running: dict[Any, Job] = {}
        while queue or running:
            while queue and len(running) < self.workers:
                job = queue.pop()
                running[task.remote(job, out_dir)] = job
            ready, _ = ray.wait(list(running), num_returns=1, timeout=WAIT_S)
            for ref, job in running.items():
                # Ray retries a task killed by its memory monitor without limit: cap it here
                if ref not in ready and attempts(job, out_dir) > max_retries + 1:
                    ray.cancel(ref, force=True)
            for ref in ready:
                job = running.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as e:  # retries exhausted: the worker kept dying
                    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                    result = failed_result(job, out_dir, f"worker died: {type(e).__name__}: {msg}")
                on_result(job, result)


def attempts(job: Job, out_dir: str) -> int:
    """How many times the job has started (its ``attempt.json``), 0 before the first."""
    try:
        return int(
            json.loads((Path(out_dir) / "jobs" / job.job_id / "attempt.json").read_text())[
                "attempt"
            ]
        )
    except (OSError, ValueError, KeyError):
        return 0


def _init_worker(cpus: int) -> None:
    os.environ.update(thread_env(cpus))


class LocalExecutor:
    """A process pool on this machine (``--no-ray``): same jobs, same results, no Ray."""

    def __init__(self, workers: int, cpus_per_job: int) -> None:
        self.workers, self.cpus = workers, cpus_per_job

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def _pool(self) -> ProcessPoolExecutor:
        # spawn: the driver runs a progress thread, and a forked child of a threaded process
        # can deadlock; workers are reused across jobs, so the import cost is paid once each
        return ProcessPoolExecutor(
            self.workers,
            mp_context=get_context("spawn"),
            initializer=_init_worker,
            initargs=(self.cpus,),
        )

    def run(self, jobs: Sequence[Job], out_dir: str, max_retries: int, on_result: OnResult) -> None:
        queue = list(reversed(jobs))
        deaths: dict[str, int] = {}
        while queue:
            pool = self._pool()
            running: dict[Future[dict[str, Any]], Job] = {}
            broken = False
            try:
                while (queue or running) and not broken:
                    while queue and len(running) < self.workers:
                        job = queue.pop()
                        running[pool.submit(run_job, job, out_dir)] = job
                    done, _ = wait(running, timeout=WAIT_S, return_when=FIRST_COMPLETED)
                    for fut in done:
                        job = running.pop(fut)
                        try:
                            on_result(job, fut.result())
                        except BrokenProcessPool:
                            broken = True
                            running[fut] = job
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
            # a dead worker breaks the whole pool: requeue what was in flight, and count a
            # death against the jobs that had started (the dead one is among them)
            for job in running.values():
                done_result = read_result(Path(out_dir) / "jobs" / job.job_id)
                if done_result is not None:
                    on_result(job, done_result)
                    continue
                if attempts(job, out_dir) > 0:
                    deaths[job.job_id] = deaths.get(job.job_id, 0) + 1
                if deaths.get(job.job_id, 0) > max_retries:
                    on_result(job, failed_result(job, out_dir, "worker died: retries exhausted"))
                else:
                    queue.append(job)
            if not broken:
                break
