"""The compact trajectory store behind every trajectory output of a run."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from chimera.core.geometry import make_pose
from chimera.core.trajectory import Trajectory, TrajectoryRecorder
from chimera.vio.recording import StateRecorder
from chimera.vio.stereo_vio import State, Status


def random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]
    return make_pose(q, rng.normal(size=(n, 3)))


def test_recorder_keeps_what_a_tum_file_can_hold_across_growth() -> None:
    rng = np.random.default_rng(0)
    poses = random_poses(50, rng)
    rec = TrajectoryRecorder(capacity=4)
    rec.add(np.arange(0, 30, dtype=np.int64) * 1000, poses[:30])
    bad = poses[30:40].copy()
    bad[2, 0, 3] = np.nan
    stamps = np.arange(30, 40, dtype=np.int64) * 1000
    stamps[5] = 3000  # older than what is recorded
    rec.add(stamps, bad)
    rec.add(40_000, poses[40])
    kept = [k for k in range(41) if k not in (32, 35)]
    assert len(rec) == len(kept) == 39
    ref = Trajectory.from_poses(np.array(kept) * 1000 * 1e-9, poses[kept])
    got = rec.trajectory()
    assert got is not None
    np.testing.assert_array_equal(got.stamps, ref.stamps)
    np.testing.assert_allclose(got.poses, ref.poses, atol=1e-12)
    np.testing.assert_array_equal(rec.stamps_ns(), np.array(kept) * 1000)


def test_recorder_snapshots_while_another_thread_records() -> None:
    rng = np.random.default_rng(1)
    poses = random_poses(10, rng)
    rec = TrajectoryRecorder(capacity=1)
    done = threading.Event()

    def record() -> None:
        for k in range(2000):
            rec.add(np.arange(10 * k, 10 * k + 10), poses)
        done.set()

    t = threading.Thread(target=record)
    t.start()
    while not done.is_set():
        snap = rec.trajectory()
        if snap is not None:  # every snapshot is a consistent prefix
            assert np.all(np.diff(snap.stamps) > 0)
            np.testing.assert_allclose(snap.positions[:10], poses[:, :3, 3])
    t.join()
    assert len(rec) == 20_000


def test_state_recorder_splits_keyframes_frames_and_imu_rate() -> None:
    rng = np.random.default_rng(2)
    poses = random_poses(8, rng)
    rec = StateRecorder()
    nan = np.full(3, np.nan)
    empty = (np.empty(0, np.int64), np.empty((0, 4, 4)))
    rec.add(State(0, np.full((4, 4), np.nan), nan, np.full(6, np.nan), False,
                  Status.INITIALIZING, *empty))  # fmt: skip
    for k in range(1, 5):
        imu = (np.array([100 * k - 50, 100 * k]), poses[2 * k - 2 : 2 * k])
        rec.add(State(100 * k, poses[2 * k - 1], nan, nan, k % 2 == 1, Status.TRACKING, *imu))
    assert len(rec.frames) == 4 and len(rec.keyframes) == 2 and len(rec.imu) == 8
    np.testing.assert_array_equal(rec.keyframes.stamps_ns(), [100, 300])
    assert rec.duration_s == pytest.approx(400e-9)
