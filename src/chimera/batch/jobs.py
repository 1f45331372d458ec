"""One job = one single command (``chimera vio|run|map|pgo``) run in-process in a worker.

A job runs exactly the code path of the command line (``chimera.cli.main``) so that a batch
row and a hand-run command can never disagree. Its folder ``DIR/jobs/<job-id>/`` holds
``job.json`` (the spec), ``config.yaml`` (the overrides), ``attempt.json`` (which process runs
it), ``log.txt``, the command's outputs and, last and atomically, ``result.json``: a job
without ``result.json`` did not finish, so a killed batch loses only the jobs in flight.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import socket
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from chimera.batch.suite import OPTION_KEYS, Suite, nested

RESULT = "result.json"


@dataclass(frozen=True)
class Job:
    """Everything a worker needs; plain data, so it pickles to any node."""

    job_id: str
    command: str
    dataset: str
    dataset_name: str
    overrides: dict[str, Any]
    repeat: int
    args: list[str] = field(default_factory=list)
    evaluate: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def job_id(
    command: str, dataset: Path, overrides: dict[str, Any], repeat: int, args: list[str]
) -> str:
    """Hash of what defines the job: stable across runs, so ``--resume`` finds the result."""
    key = json.dumps(
        [command, str(dataset), sorted(overrides.items()), repeat, args],
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(key.encode()).hexdigest()[:12]


def expand_jobs(suite: Suite, datasets: list[tuple[str, Path]]) -> list[Job]:
    """datasets × grid settings × repeats, in that nesting order."""
    jobs = []
    for name, path in datasets:
        for setting in suite.settings():
            for r in range(suite.repeat):
                jobs.append(
                    Job(
                        job_id(suite.command, path, setting, r, suite.args),
                        suite.command,
                        str(path),
                        name,
                        setting,
                        r,
                        list(suite.args),
                        list(suite.evaluate),
                    )
                )
    return jobs


def read_result(job_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((job_dir / RESULT).read_text())
    except (OSError, ValueError):
        return None


def command_line(job: Job, job_dir: Path) -> list[str]:
    """The argv of the single command this job stands for."""
    option_keys = OPTION_KEYS.get(job.command, {})
    config = {k: v for k, v in job.overrides.items() if not k.startswith("--")}
    options: list[str] = list(job.args)
    for key, value in job.overrides.items():
        opt = key if key.startswith("--") else option_keys.get(key)
        if opt is None:
            continue
        config.pop(key, None)
        if value is True:
            options.append(opt)
        elif value is not False:
            options += [opt, str(value)]
    argv = [job.command, job.dataset]
    if job.command == "pgo":
        return [*argv, "--report", str(job_dir / "report.json"), *options]
    tree = nested(config)
    if job.command == "map":
        tree = tree.get("mapping", {})
        if "--trajectory" not in options and "--ground-truth-poses" not in options:
            options.append("--ground-truth-poses")
    elif job.command == "vio":
        tree.setdefault("vio", {})  # a root config: `chimera vio` then reads its vio section
    # JSON is YAML: the per-job overrides, readable by `--config` and by a person
    (job_dir / "config.yaml").write_text(json.dumps(tree, indent=2) + "\n")
    out = job_dir if job.command == "run" else job_dir / "output"
    if job.command != "map":  # the one command without a progress switch
        options.append("--no-progress")
    return [
        *argv,
        "--output-dir",
        str(out),
        "--config",
        str(job_dir / "config.yaml"),
        *options,
    ]


def run_job(job: Job, out_dir: str) -> dict[str, Any]:
    """Run one job in this process; write and return its result (never raises for job errors).

    A retried job (its worker died) starts again from an empty folder: the attempt count is
    kept in ``attempt.json``.
    """
    from chimera.io.atomic import atomic_write_json

    job_dir = Path(out_dir) / "jobs" / job.job_id
    attempts = 1
    with contextlib.suppress(OSError, ValueError, KeyError):
        attempts = json.loads((job_dir / "attempt.json").read_text())["attempt"] + 1
    if job_dir.exists():
        shutil.rmtree(job_dir)
    job_dir.mkdir(parents=True)
    atomic_write_json(job_dir / "job.json", job.to_json())
    atomic_write_json(
        job_dir / "attempt.json",
        {
            "attempt": attempts,
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.time(),
        },
    )
    _reset_peak_rss()
    t0 = time.perf_counter()
    code, error = _invoke(command_line(job, job_dir), job_dir / "log.txt")
    wall = time.perf_counter() - t0
    result: dict[str, Any] = {
        "job_id": job.job_id,
        "dataset": job.dataset_name,
        "overrides": job.overrides,
        "repeat": job.repeat,
        "status": "ok" if code == 0 else "failed",
        "exit_code": code,
        "error": error,
        "attempts": attempts,
        "wall_s": wall,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "node_id": _ray_node_id(),
    }
    from chimera.batch.metrics import collect_metrics

    try:
        metrics, perf = collect_metrics(job, job_dir)
    except Exception as e:  # a metric that cannot be computed is recorded, not fatal
        metrics, perf = {"metrics_error": f"{type(e).__name__}: {e}"}, {}
    result["metrics"] = metrics
    result["rtf"] = perf.get("rtf")
    result["peak_rss_mb"] = perf.get("peak_rss_mb") or _peak_rss_mb()
    atomic_write_json(job_dir / RESULT, result)
    return result


def failed_result(job: Job, out_dir: str, error: str) -> dict[str, Any]:
    """The result of a job the driver gave up on (its worker died more than allowed)."""
    from chimera.io.atomic import atomic_write_json

    job_dir = Path(out_dir) / "jobs" / job.job_id
    attempts = 0
    with contextlib.suppress(OSError, ValueError, KeyError):
        attempts = json.loads((job_dir / "attempt.json").read_text())["attempt"]
    result = {
        "job_id": job.job_id,
        "dataset": job.dataset_name,
        "overrides": job.overrides,
        "repeat": job.repeat,
        "status": "failed",
        "exit_code": None,
        "error": error,
        "attempts": attempts,
        "wall_s": None,
        "metrics": {},
        "rtf": None,
        "peak_rss_mb": None,
    }
    atomic_write_json(job_dir / RESULT, result)
    return result


def _invoke(argv: list[str], log_path: Path) -> tuple[int, str | None]:
    """``chimera.cli.main(argv)`` with its console output in ``log_path``: (exit code, error)."""
    from chimera.cli import main

    buf = io.StringIO()
    code = 0
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except Exception as e:  # an unexpected bug in a job must not take the batch down
            traceback.print_exc()
            code = 1
            buf.write(f"error: {type(e).__name__}: {e}\n")
    text = buf.getvalue()
    log_path.write_text(f"$ chimera {' '.join(argv)}\n{text}")
    if code == 0:
        return 0, None
    return code, error_line(text, code)


def error_line(text: str, code: int) -> str:
    """The one line that says why: ``error: ...`` of a ChimeraError, or the message in the
    boxed usage error of a bad option."""
    lines = [ln.strip().strip("│╭╮╰╯─ ") for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    errors = [ln for ln in lines if ln.startswith("error:")]
    if errors:
        return errors[0]
    if "Error" in lines[:-1]:
        return "error: " + lines[lines.index("Error") + 1]
    return lines[-1] if lines else f"exit code {code}"


def _reset_peak_rss() -> None:
    """Linux: start the high-water mark afresh, so a reused worker reports this job's peak."""
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def _peak_rss_mb() -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _ray_node_id() -> str | None:
    import sys

    if "ray" not in sys.modules:
        return None
    import ray

    if not ray.is_initialized():
        return None
    return str(ray.get_runtime_context().get_node_id())
