"""The ground truth a run's evaluation scores the map against, read and thinned in a background
thread from the end of the data on, while the stages finish their last keyframes, the final
PGO and mesh, and the outputs are written (the reading, the thinning kernels and the KD-tree
leave the GIL most of the time), so the evaluation after the outputs starts with it ready. Not
earlier: held through the run, the room 8520's peak RSS rose by 65 MB. A module of its own: the
runner starts it without importing the report's plotting (matplotlib), which the same thread
imports afterwards.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future

from chimera.eval.map_metrics import GroundTruth, prepare_ground_truth
from chimera.system.system import SlamSystem


def prefetch_ground_truth(
    system: SlamSystem, warm_report: bool = True
) -> Future[GroundTruth | None]:
    """Read and thin the dataset's ground-truth points in a daemon thread (the reading, the
    thinning kernels and the KD-tree release the GIL most of the time); the future's value is
    None without them or without a map. ``warm_report``: import the report's plotting after."""
    future: Future[GroundTruth | None] = Future()

    def prepare() -> None:
        try:
            gt = system.dataset.gt_points() if system.mapping is not None else None
            truth = None
            if gt is not None:
                points, labels = gt
                semantic = system.dataset.has_semantics
                truth = prepare_ground_truth(
                    points, labels if semantic else None, system.config.eval.gt_resolution
                )
            future.set_result(truth)
        except BaseException as e:  # re-raised where the evaluation awaits it
            future.set_exception(e)
            return
        if warm_report:
            import chimera.eval.report  # noqa: F401

    threading.Thread(target=prepare, name="chimera-gt-points", daemon=True).start()
    return future
