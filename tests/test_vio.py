"""End-to-end VIO: the pipeline on frames rendered in memory by ``chimera.datasets`` (half-size
images, a few seconds), with and without injected sensor faults, the CLI, and real EuRoC."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pytest

from chimera.core.trajectory import Trajectory
from chimera.datasets import (
    EUROC_CAM0,
    EUROC_CAM1,
    EUROC_IMU,
    make_scene,
    make_trajectory,
    render,
    simulate_imu,
)
from chimera.errors import DataError
from chimera.io.sensor_yaml import ImuCalibration
from chimera.vio import KeyframeJob, State, StereoRig, StereoVio, VioConfig
from chimera.vio.tracking import TrackingStep

SCALE = 0.5
FRAME_EVERY = 10  # 200 Hz IMU, 20 Hz cameras


@dataclass
class _Cam:
    """A CameraModel seen through the reader's CameraCalibration interface."""

    model: object

    @property
    def T_BS(self) -> np.ndarray:
        return self.model.T_BS

    @property
    def K(self) -> np.ndarray:
        return self.model.K

    @property
    def distortion(self) -> np.ndarray:
        return np.asarray(self.model.distortion)

    @property
    def resolution(self) -> tuple[int, int]:
        return (self.model.width, self.model.height)


class SynthFrame:
    """A frame rendered on first access, like the reader's lazily loaded StereoFrame."""

    def __init__(self, seq: SynthSequence, j: int, lo: int, hi: int):
        self.seq, self.j = seq, j
        self.stamp_ns = int(seq.imu_ns[j * FRAME_EVERY])
        self.imu_stamps_ns = seq.imu_ns[lo:hi]
        self.imu_acc = seq.imu.acc[lo:hi]
        self.imu_gyro = seq.imu.gyro[lo:hi]
        self.blank = False
        self.no_right = False

    @cached_property
    def left(self) -> np.ndarray:
        if self.blank:
            return np.full((self.seq.cam0.height, self.seq.cam0.width), 128, np.uint8)
        return self.seq.render(self.j, 0)

    @cached_property
    def right(self) -> np.ndarray | None:
        if self.no_right:
            return None
        if self.blank:
            return np.full((self.seq.cam1.height, self.seq.cam1.width), 128, np.uint8)
        return self.seq.render(self.j, 1)


class SynthSequence:
    def __init__(self, duration: float, seed: int = 0, scene: str = "room"):
        self.world = make_scene(scene, seed)
        self.traj = make_trajectory(self.world, duration, seed)
        self.cam0, self.cam1 = EUROC_CAM0.scaled(SCALE), EUROC_CAM1.scaled(SCALE)
        n = int(np.floor(duration * 200 + 1e-9)) + 1
        t = np.arange(n) / 200.0
        self.imu_ns = 1_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
        self.imu = simulate_imu(self.traj, t, EUROC_IMU, seed=seed)
        self.frame_t = t[::FRAME_EVERY]
        self.gt_poses = self.traj.state(self.frame_t).poses
        self.rig = StereoRig.from_calibration(_Cam(self.cam0), _Cam(self.cam1))
        self._images: dict[tuple[int, int], np.ndarray] = {}
        self.imu_cal = ImuCalibration(
            np.eye(4),
            200.0,
            EUROC_IMU.gyro_noise_density,
            EUROC_IMU.gyro_random_walk,
            EUROC_IMU.acc_noise_density,
            EUROC_IMU.acc_random_walk,
        )

    def render(self, j: int, cam: int) -> np.ndarray:
        """Rendered once per (frame, camera): both tests share the images."""
        if (j, cam) not in self._images:
            model = self.cam0 if cam == 0 else self.cam1
            T = self.gt_poses[j] @ model.T_BS
            self._images[j, cam] = render(self.world, model, T, 2.0, 2 * j + cam)[0]
        return self._images[j, cam]

    def frames(self, imu_drop: tuple[float, float] | None = None) -> list[SynthFrame]:
        """Frames with IMU in (previous, this frame]; ``imu_drop`` removes the [t0, t1) samples."""
        keep = np.ones(len(self.imu_ns), bool)
        if imu_drop is not None:
            tt = (self.imu_ns - self.imu_ns[0]) * 1e-9
            keep = ~((tt >= imu_drop[0]) & (tt < imu_drop[1]))
        out = []
        for j in range(len(self.frame_t)):
            hi = j * FRAME_EVERY + 1
            lo = 0 if j == 0 else (j - 1) * FRAME_EVERY + 1
            f = SynthFrame(self, j, lo, hi)
            sel = keep[lo:hi]
            f.imu_stamps_ns, f.imu_acc, f.imu_gyro = (
                f.imu_stamps_ns[sel],
                f.imu_acc[sel],
                f.imu_gyro[sel],
            )
            out.append(f)
        return out

    def gt_trajectory(self) -> Trajectory:
        return Trajectory.from_poses(self.imu_ns[::FRAME_EVERY] * 1e-9, self.gt_poses)


def umeyama_ate(gt: np.ndarray, est: np.ndarray) -> float:
    """RMSE after the rigid alignment minimizing it (Umeyama without scale)."""
    mg, me = gt.mean(0), est.mean(0)
    U, _, Vt = np.linalg.svd((gt - mg).T @ (est - me))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    aligned = (est - me) @ R.T + mg
    return float(np.sqrt(np.mean(np.sum((aligned - gt) ** 2, axis=1))))


def run(seq: SynthSequence, frames: list[SynthFrame], config: VioConfig | None = None):
    pipe = StereoVio(seq.rig, seq.imu_cal, config or VioConfig())
    est, idx = [], []
    for _j, f in enumerate(frames):
        s = pipe.process(f)
        if s.initialized:
            est.append(s.pose[:3, 3])
            idx.append(f.j)
    assert est, "never initialized"
    gt = seq.gt_poses[np.array(idx), :3, 3]
    return pipe, umeyama_ate(gt, np.array(est)), len(est)


@pytest.fixture(scope="module")
def room() -> SynthSequence:
    return SynthSequence(4.0, seed=2)


def test_end_to_end_on_a_short_synthetic_sequence(room):
    pipe, ate, n = run(room, room.frames())
    assert pipe.report.init_method == "static"
    assert n >= 60 and pipe.report.keyframes >= 8
    assert pipe.backend.stats.failures == 0
    assert ate < 0.03, ate
    # simulated noise at the sensor.yaml densities: the noise model is left as it is
    assert pipe.report.imu_noise_inflation == (1.0, 1.0)
    # both IMU buffers forget what no later step reads (the still start: 1.5 s of 4 s)
    held_s = pipe.config.init.static_window_s + 0.5 + 0.5
    assert len(pipe.tracking.imu) <= held_s * 200 and len(pipe.estimation.imu) <= 0.5 * 200


def test_frontend_and_backend_steps_in_two_threads(room):
    """Kimera's split: ``track`` in one thread, ``estimate`` in another, joined by a queue; the
    frontend then predicts from whatever estimate the backend has published so far."""
    pipe = StereoVio(room.rig, room.imu_cal, VioConfig())
    jobs: queue.Queue = queue.Queue(4)
    threads: set[int] = set()

    def frontend() -> None:
        for f in room.frames():
            jobs.put((f.j, pipe.track(f)))
        jobs.put(None)

    worker = threading.Thread(target=frontend)
    worker.start()
    est, idx = [], []
    while (item := jobs.get()) is not None:
        j, result = item
        state = result if isinstance(result, State) else pipe.estimate(result)
        threads.add(threading.get_ident())
        if state.initialized:
            est.append(state.pose[:3, 3])
            idx.append(j)
    worker.join()
    assert threads == {threading.get_ident()} and worker.ident not in threads
    assert pipe.report.init_method == "static" and pipe.report.keyframes >= 8
    assert idx == sorted(idx) and len(idx) >= 60
    assert umeyama_ate(room.gt_poses[np.array(idx), :3, 3], np.array(est)) < 0.03


def _lagged_run(seq: SynthSequence, concurrent: bool) -> tuple[list[State], set[int]]:
    """Track each frame from the estimate of the keyframe before last, so the estimation of a
    keyframe overlaps the tracking of the frames after it (``concurrent``: in a worker thread;
    otherwise deferred, in this thread). Same inputs to both steps in both cases."""
    vio = StereoVio(seq.rig, seq.imu_cal, VioConfig())
    pool = ThreadPoolExecutor(1) if concurrent else None
    threads: set[int] = set()

    def estimate(job: KeyframeJob) -> State:
        threads.add(threading.get_ident())
        return vio.estimation.estimate(job)

    pending: Future[State] | Callable[[], State] | None = None
    visible = None  # what the tracking step may read: published by the job before last
    states: list[State] = []

    def finish() -> None:
        if pending is not None:
            states.append(pending.result() if isinstance(pending, Future) else pending())

    for f in seq.frames():
        r = vio.tracking.track(f, visible)
        if isinstance(r, State):
            states.append(r)
            continue
        finish()
        visible = vio.estimation.published
        pending = pool.submit(estimate, r) if pool else (lambda job=r: estimate(job))
    finish()
    if pool:
        pool.shutdown()
    return states, threads


def test_steps_share_no_mutable_state(room):
    """``estimate`` in a worker thread while ``track`` runs gives the deferred sequential
    trajectory bit for bit: neither step reads what the other writes but the job and the
    published estimate."""
    seq_states, seq_threads = _lagged_run(room, concurrent=False)
    par_states, par_threads = _lagged_run(room, concurrent=True)
    assert seq_threads == {threading.get_ident()} and threading.get_ident() not in par_threads
    assert [s.stamp_ns for s in par_states] == [s.stamp_ns for s in seq_states]
    for a, b in zip(seq_states, par_states, strict=True):
        assert a.status == b.status and a.is_keyframe == b.is_keyframe
        for x, y in ((a.pose, b.pose), (a.velocity, b.velocity), (a.imu_poses, b.imu_poses)):
            assert x.tobytes() == y.tobytes()
    # and the lagged trajectory is a real estimate, not NaN everywhere
    frame_index = {f.stamp_ns: f.j for f in room.frames()}
    used = [s for s in seq_states if s.initialized]
    assert sum(s.is_keyframe for s in seq_states) >= 8 and len(used) >= 60
    gt = room.gt_poses[[frame_index[s.stamp_ns] for s in used], :3, 3]
    assert umeyama_ate(gt, np.array([s.pose[:3, 3] for s in used])) < 0.03


def _pose_bytes(seq: SynthSequence) -> list[bytes]:
    vio = StereoVio(seq.rig, seq.imu_cal, VioConfig())
    return [vio.process(f).pose.tobytes() for f in seq.frames()]


def test_two_instances_in_two_threads_match_one_run(room):
    """No module-level state: two StereoVio side by side give the one-run result bit for bit."""
    ref = _pose_bytes(room)
    with ThreadPoolExecutor(2) as pool:
        both = list(pool.map(_pose_bytes, [room, room]))
    assert both == [ref, ref]
    assert sum(np.isfinite(np.frombuffer(p)).all() for p in ref) >= 60


class _ListedFrame(SynthFrame):
    """A frame like the dataset reader's: it says it lists a right image, which it decodes
    (counted) each time it is read, or fails to (``fail_right``)."""

    def __init__(self, seq: SynthSequence, j: int, lo: int, hi: int):
        super().__init__(seq, j, lo, hi)
        self.right_listed = True
        self.fail_right = False
        self.right_reads = 0

    @property  # type: ignore[override]
    def right(self) -> np.ndarray | None:
        self.right_reads += 1
        if self.fail_right:
            raise DataError("unreadable image")
        return self.seq.render(self.j, 1)


def _listed(seq: SynthSequence) -> list[_ListedFrame]:
    out = []
    for f in seq.frames():
        g = _ListedFrame(seq, f.j, 0, 0)
        g.imu_stamps_ns, g.imu_acc, g.imu_gyro = f.imu_stamps_ns, f.imu_acc, f.imu_gyro
        out.append(g)
    return out


def _states(seq: SynthSequence, frames: list, prepare: bool) -> list[State]:
    vio = StereoVio(seq.rig, seq.imu_cal, VioConfig())
    out = []
    for f in frames:
        if prepare:
            vio.prepare(f)  # as the runner's frame reader does, ahead of tracking
        out.append(vio.process(f))
    vio.close()
    return out


def _bytes(states: list[State]) -> list[bytes]:
    return [s.pose.tobytes() + s.imu_poses.tobytes() for s in states]


def test_prepared_frames_and_keyframe_only_right_images_change_nothing(room):
    """The left image rectified ahead (another thread in a run) and the right one decoded only
    on keyframes give the states, IMU-rate poses included, of frames read in full, bit for
    bit; non-keyframes never decode their right image."""
    ref = _states(room, room.frames(), prepare=False)
    frames = _listed(room)
    got = _states(room, frames, prepare=True)
    assert _bytes(got) == _bytes(ref)
    frontend_kfs = [s.frontend is not None and s.frontend.is_keyframe for s in got]
    assert [f.right_reads for f in frames] == [int(k) for k in frontend_kfs]
    assert 0 < sum(frontend_kfs) < len(frames) / 2


def test_an_unreadable_right_image_costs_only_that_keyframes_stereo(room):
    frames = _listed(room)
    for f in frames[40:52]:  # moving: a keyframe every ~4 frames
        f.fail_right = True
    vio = StereoVio(room.rig, room.imu_cal, VioConfig())
    states = [vio.process(f) for f in frames]
    failed = [s.frontend is not None and s.frontend.is_keyframe for s in states[40:52]]
    assert 0 < sum(failed) < 12  # the non-keyframes among them never read it
    assert vio.report.frames_without_right == sum(failed)
    kinds = [e["kind"] for e in vio.report.events]
    assert kinds.count("no_right_image") == sum(failed)
    assert all(np.isfinite(s.pose).all() for s in states[-10:])


def _propagate_per_stamp(self, stamps):
    """The plain computation the one-pass IMU-rate poses must equal: one ``_propagate`` per
    IMU stamp."""
    if self._base is None or len(stamps) == 0:
        return np.empty(0, np.int64), np.empty((0, 4, 4))
    stamps = stamps[stamps > self._prop_t]
    poses = [self._propagate(int(t)).pose for t in stamps]
    return stamps, np.array(poses).reshape(-1, 4, 4)


def test_imu_rate_poses_match_one_propagation_per_stamp(room, monkeypatch):
    """The IMU-rate poses integrated in one pass per frame are those of one ``_propagate``
    per IMU stamp (the plain computation), bit for bit."""
    fast = _states(room, room.frames(), prepare=False)

    monkeypatch.setattr(TrackingStep, "_propagate_samples", _propagate_per_stamp)
    plain = _states(room, room.frames(), prepare=False)
    assert _bytes(fast) == _bytes(plain)
    assert sum(len(s.imu_stamps_ns) for s in fast) > 5 * len(fast)


def _lagging_states(seq: SynthSequence) -> list[State]:
    """Frames tracked while the estimation step runs one keyframe behind (as in a threaded
    run): every new estimate starts further back than the last IMU-rate pose."""
    vio = StereoVio(seq.rig, seq.imu_cal, VioConfig())
    out, waiting = [], []
    for f in seq.frames():
        r = vio.track(f)
        if isinstance(r, State):
            out.append(r)
        else:
            waiting.append(r)
        if len(waiting) > 1:
            out.append(vio.estimate(waiting.pop(0)))
    out.extend(vio.estimate(job) for job in waiting)
    return out


def test_imu_rate_poses_behind_a_lagging_estimate_match_one_propagation_per_stamp(
    room, monkeypatch
):
    calls = []
    propagate = TrackingStep._propagate

    def counted(self, t_ns):
        calls.append(t_ns)
        return propagate(self, t_ns)

    monkeypatch.setattr(TrackingStep, "_propagate", counted)
    fast = _lagging_states(room)
    predicted = sum(1 for s in fast if s.initialized and not s.is_keyframe)
    assert len(calls) > predicted  # the first stamp after a new estimate, on its own

    monkeypatch.setattr(TrackingStep, "_propagate_samples", _propagate_per_stamp)
    plain = _lagging_states(room)
    assert _bytes(fast) == _bytes(plain)
    assert sum(len(s.imu_stamps_ns) for s in fast) > 5 * len(fast)


def test_importing_the_vio_config_loads_no_solver_or_vision_library():
    code = (
        "import sys, chimera.vio.config, chimera.vio; "
        "print(sorted(m for m in ('gtsam', 'cv2', 'numba') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    import chimera.vio

    for name in chimera.vio.__all__:  # every lazy name resolves to the object it names
        assert getattr(chimera.vio, name).__name__ == name
    with pytest.raises(AttributeError):
        chimera.vio.run_vio  # noqa: B018


def test_sensor_faults_are_absorbed_and_reported(room):
    frames = room.frames(imu_drop=(2.2, 2.7))  # a 0.5 s IMU gap while moving
    del frames[45:48]  # three dropped frames
    for f in frames[50:70]:  # one second of blank (textureless) images
        f.blank = True
    for f in frames[20:26]:
        f.no_right = True
    frames.insert(30, frames[28])  # a stale frame arriving again: skipped
    pipe, ate, n = run(room, frames)
    r = pipe.report
    assert r.imu_gaps == 1 and 0.45 < r.longest_imu_gap_s < 0.6
    assert r.dropped_frames == 3
    assert r.blank_frames == 20
    assert r.frames_without_right == 6
    assert any(e["kind"] == "out_of_order_frame" for e in r.events)
    assert n >= len(frames) - 12  # every frame after initialization (~0.5 s) has a state
    assert ate < 0.25, ate


@pytest.mark.slow
def test_cli_on_real_euroc_micro_tracks_real_images_and_drifts_little_at_rest(
    euroc_micro, tmp_path
):
    """The 74 frames of the micro clip that overlap the ground truth show a drone standing on
    the ground (<= 2.6 mm per axis; a constant pose scores ATE 0.08 cm), so this clip cannot
    test motion accuracy (tests/test_vio_conditions.py does, on real V1_02 motion and IMU). It
    shows the frontend on real images (real exposure, vignetting, rolling texture) and the
    drift at rest on a real IMU with rotors running: measured 296 tracks per frame, every
    keyframe stereo-valid, 1.9 cm largest displacement from the first frame estimate."""
    from chimera.cli import main
    from chimera.io import read_tum
    from chimera.io.euroc import EurocDataset

    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["vio", str(euroc_micro), "--output-dir", str(out), "--no-progress", "--sequential"])
    assert e.value.code in (0, None)
    for name in (
        "trajectory.tum",
        "trajectory_frames.tum",
        "trajectory_imu.tum",
        "timing.json",
        "config.yaml",
        "status.json",
    ):
        assert (out / name).is_file(), name
    status = json.loads((out / "status.json").read_text())
    assert status["finished"] and status["initialization"]["method"] == "static"
    assert status["tracked_features_per_frame"] > 150
    counts = status["frontend_status_counts"]
    assert counts.get("stereo_valid", 0) >= status["keyframes"] >= 5
    timing = json.loads((out / "timing.json").read_text())
    assert timing["backend_per_keyframe"]["count"] >= 5
    gt = EurocDataset.open(euroc_micro).ground_truth.trajectory()
    frames = read_tum(out / "trajectory_frames.tum")
    at_rest = (frames.stamps >= gt.stamps[0]) & (frames.stamps <= gt.stamps[-1])
    assert at_rest.sum() >= 70
    p = frames.positions[at_rest]
    assert np.linalg.norm(p - p[0], axis=1).max() < 0.04  # drift at rest, no alignment
    imu = read_tum(out / "trajectory_imu.tum")
    assert len(imu) > 5 * len(frames)


def test_cli_reports_a_missing_dataset_in_one_line(tmp_path, capsys):
    from chimera.cli import main

    with pytest.raises(SystemExit) as e:
        main(["vio", str(tmp_path / "nope"), "--output-dir", str(tmp_path / "o"), "--no-progress"])
    assert e.value.code == 1
