"""The VIO's estimation step in a child process: same jobs, same result as in the thread, and
its failures surface in the parent."""

from __future__ import annotations

import dataclasses
import os
import signal

import numpy as np
import pytest

from chimera.errors import SolverError
from chimera.vio.config import VioConfig
from chimera.vio.remote import RemoteEstimation
from chimera.vio.state import State
from chimera.vio.stereo_vio import StereoVio
from test_vio import SynthSequence


@pytest.fixture(scope="module")
def room() -> SynthSequence:
    return SynthSequence(3.0, seed=2)


def _run(seq: SynthSequence, in_process: bool) -> tuple[StereoVio, list[State]]:
    vio = StereoVio(seq.rig, seq.imu_cal, VioConfig())
    if in_process:
        vio.estimate_in_process(landmark_min_observations=2)
    try:
        return vio, [vio.process(f) for f in seq.frames()]
    finally:
        vio.close()


def test_a_child_process_gives_the_in_thread_result_bit_for_bit(room: SynthSequence) -> None:
    ref_vio, ref = _run(room, in_process=False)
    vio, states = _run(room, in_process=True)
    assert isinstance(vio.estimation, RemoteEstimation)
    assert vio.estimation._proc.pid != os.getpid() and not vio.estimation._proc.is_alive()
    assert [s.stamp_ns for s in states] == [s.stamp_ns for s in ref]
    for a, b in zip(ref, states, strict=True):
        assert a.status == b.status and a.is_keyframe == b.is_keyframe
        for x, y in ((a.pose, b.pose), (a.velocity, b.velocity), (a.bias, b.bias)):
            assert x.tobytes() == y.tobytes()
        # the parent's frontend output (with its images) goes with the state
        assert (a.frontend is None) == (b.frontend is None)
        if b.is_keyframe and b.frontend is not None:
            assert b.frontend.left_rect is not None
    assert sum(s.is_keyframe and s.initialized for s in states) >= 6
    assert dataclasses.asdict(vio.estimation.report) == dataclasses.asdict(
        ref_vio.estimation.report
    )
    assert vio.backend.stats.as_dict() == ref_vio.backend.stats.as_dict()
    assert len(vio.backend_ms) == len(ref_vio.backend_ms) > 0
    assert vio.report.events == ref_vio.report.events
    assert vio.report.n_events == ref_vio.report.n_events >= 1  # "initialized" at least
    lm_ref = ref_vio.backend.landmarks(2)
    lm = vio.backend.landmarks(2)
    assert lm.keys() == lm_ref.keys() and len(lm) > 20
    assert all(np.array_equal(lm[k], lm_ref[k]) for k in lm)
    assert vio.estimation.child_cpu_s > 0


def test_an_error_in_the_child_is_raised_in_the_parent(room: SynthSequence) -> None:
    vio = StereoVio(room.rig, room.imu_cal, VioConfig())
    vio.estimate_in_process()
    try:
        job = None
        for f in room.frames():
            r = vio.track(f)
            if not isinstance(r, State):
                job = r
                break
        assert job is not None
        stamps, acc, gyro = job.imu
        bad = dataclasses.replace(job, imu=(stamps, acc[:, :2], gyro))  # acc with 2 columns
        with pytest.raises((ValueError, IndexError)):
            vio.estimate(bad)
        # a dead child is one clear error, not a hang
        assert isinstance(vio.estimation, RemoteEstimation)
        os.kill(vio.estimation._proc.pid, signal.SIGKILL)
        vio.estimation._proc.join(10)
        with pytest.raises(SolverError, match="backend process died"):
            vio.estimate(job)
    finally:
        vio.close()
