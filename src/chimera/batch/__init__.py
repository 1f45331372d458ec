"""``chimera batch``: one command over many datasets and settings, on Ray or a process pool.

SUITE.yaml → jobs (dataset × grid setting × repeat, each a single command run in-process in a
worker) → one atomic ``result.json`` per job → ``summary.csv``, ``summary.md`` and ``plots/``.
Ray is optional (``pip install 'chimera-slam[batch]'``); ``--no-ray`` needs nothing extra.
"""

from chimera.batch.driver import BatchOutcome, BatchPlan, plan_batch, run_batch
from chimera.batch.jobs import Job, expand_jobs, run_job
from chimera.batch.suite import Suite, load_suite

__all__ = [
    "BatchOutcome",
    "BatchPlan",
    "Job",
    "Suite",
    "expand_jobs",
    "load_suite",
    "plan_batch",
    "run_batch",
    "run_job",
]
