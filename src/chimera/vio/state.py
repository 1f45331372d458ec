"""What the two VIO steps hand each other and their caller: the per-frame ``State``, the
keyframe's ``KeyframeJob`` (tracking → estimation) and the shared incident log."""

from __future__ import annotations

import enum
import threading
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from chimera.vio.backend import NavEstimate
from chimera.vio.frontend import FrontendOutput

#: At most this many individual events are listed in the report (counts are always complete).
MAX_LISTED_EVENTS = 200


class Status(enum.StrEnum):
    INITIALIZING = "initializing"
    SKIPPED = "skipped"  # out-of-order frame: ignored
    TRACKING = "tracking"
    STATIONARY = "stationary"
    VISION_LOST = "vision_lost"
    RECOVERED = "recovered"


class FrameLike(Protocol):
    """What ``track`` reads from a frame (``chimera.io.euroc.StereoFrame`` fits)."""

    @property
    def stamp_ns(self) -> int: ...
    @property
    def imu_stamps_ns(self) -> np.ndarray: ...
    @property
    def imu_acc(self) -> np.ndarray: ...
    @property
    def imu_gyro(self) -> np.ndarray: ...
    @property
    def left(self) -> np.ndarray: ...
    @property
    def right(self) -> np.ndarray | None: ...


@dataclass
class State:
    """The estimate after one frame. ``pose`` is T_world_body (4x4); bias is [acc, gyro]."""

    stamp_ns: int
    pose: np.ndarray
    velocity: np.ndarray
    bias: np.ndarray
    is_keyframe: bool
    status: Status
    imu_stamps_ns: np.ndarray  # IMU-rate propagation over this frame's samples
    imu_poses: np.ndarray  # (n, 4, 4)
    frontend: FrontendOutput | None = None

    @classmethod
    def of(
        cls,
        est: NavEstimate,
        is_kf: bool,
        status: Status,
        out: FrontendOutput | None,
        imu_stamps: np.ndarray,
        imu_poses: np.ndarray,
    ) -> State:
        return cls(
            est.stamp_ns,
            est.pose,
            est.velocity,
            est.bias,
            is_kf,
            status,
            imu_stamps,
            imu_poses,
            out,
        )

    @classmethod
    def without_estimate(cls, stamp: int, out: FrontendOutput | None, status: Status) -> State:
        """A frame before initialization (or skipped): NaN pose, velocity and bias."""
        nan = np.full(3, np.nan)
        return cls(
            stamp,
            np.full((4, 4), np.nan),
            nan,
            np.full(6, np.nan),
            False,
            status,
            np.empty(0, np.int64),
            np.empty((0, 4, 4)),
            out,
        )

    @property
    def initialized(self) -> bool:
        """The state carries an estimate (the pipeline is initialized, the frame was used)."""
        return self.status not in (Status.INITIALIZING, Status.SKIPPED)

    @property
    def t(self) -> float:
        """Stamp in seconds."""
        return self.stamp_ns * 1e-9


@dataclass
class KeyframeJob:
    """A keyframe from the tracking step to the estimation step: everything the latter reads.

    The tracking step never touches a job again once it has returned it.
    """

    out: FrontendOutput
    imu: tuple[np.ndarray, np.ndarray, np.ndarray]  # (stamps, acc, gyro) since the last job
    initializing: bool  # the frontend had no estimate yet when it made the job
    init_state: NavEstimate | None  # a start state found at this frame (still / ground truth)
    init_method: str | None
    imu_gap_s: float  # longest IMU gap since the previous keyframe
    reinit_guess: NavEstimate | None  # propagated state: the gap broke the IMU chain
    imu_stamps_ns: np.ndarray  # IMU-rate propagation over this frame's samples
    imu_poses: np.ndarray

    @property
    def stamp_ns(self) -> int:
        return self.out.stamp_ns


class EventLog:
    """Incidents of both steps in the order they happened; the steps may run in two threads,
    so it has its own lock."""

    def __init__(self, max_listed: int = MAX_LISTED_EVENTS) -> None:
        self.max_listed = max_listed
        self._lock = threading.Lock()
        self._events: list[dict[str, Any]] = []
        self._count = 0

    def record(self, stamp_ns: int, kind: str, **detail: Any) -> None:
        with self._lock:
            self._count += 1
            if len(self._events) < self.max_listed:
                self._events.append({"t": stamp_ns * 1e-9, "kind": kind, **detail})

    def merge(self, events: list[dict[str, Any]], count: int) -> None:
        """Append events recorded by another log (a step in another process): ``events`` are
        the ones it listed, ``count`` how many it recorded in all."""
        with self._lock:
            self._count += count
            room = max(self.max_listed - len(self._events), 0)
            self._events.extend(dict(e) for e in events[:room])

    def snapshot(self) -> tuple[list[dict[str, Any]], int]:
        """The listed events (copied) and the total count."""
        with self._lock:
            return [dict(e) for e in self._events], self._count
