"""IMU handling: GTSAM preintegration parameters from sensor.yaml, a sample buffer that integrates
over arbitrary time intervals, and gyro-only rotation prediction for the frontend's KLT.

Conventions: body = IMU frame, world z up, gravity (0, 0, -g). A measurement at stamp s_k is
held over [s_k, s_{k+1}] (zero-order hold, as Kimera); intervals cut at frame stamps are split
exactly, so preintegration between keyframes never double-counts or drops a sample.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np

from chimera.core.geometry import so3_exp
from chimera.io.sensor_yaml import ImuCalibration
from chimera.vio.config import ImuConfig

#: Longest single integration step (s); longer held segments (IMU gaps) are subdivided.
MAX_STEP_S = 0.0101
#: Fewest samples a noise measurement is made from.
MIN_NOISE_SAMPLES = 20


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time densities actually used (after scaling)."""

    gyro_sigma: float
    acc_sigma: float
    gyro_rw: float
    acc_rw: float
    integration_sigma: float
    gravity: float
    gap_inflation: float = 100.0
    #: per keyframe interval, the noise measured on its own samples times this weight is used
    #: where it exceeds the model by ``inflation_threshold`` (0 = the fixed model)
    interval_noise_weight: float = 0.0
    inflation_threshold: float = 2.0
    max_inflation: float = 50.0
    #: per-axis factors on the densities (the interval model inflates each axis on its own)
    gyro_axes: tuple[float, float, float] = (1.0, 1.0, 1.0)
    acc_axes: tuple[float, float, float] = (1.0, 1.0, 1.0)
    interval_noise_per_axis: bool = False

    @classmethod
    def from_calibration(cls, cal: ImuCalibration, cfg: ImuConfig) -> ImuNoise:
        return cls(
            gyro_sigma=cal.gyro_noise_density * cfg.gyro_noise_scale,
            acc_sigma=cal.acc_noise_density * cfg.acc_noise_scale,
            gyro_rw=cal.gyro_random_walk * cfg.gyro_random_walk_scale,
            acc_rw=cal.acc_random_walk * cfg.acc_random_walk_scale,
            integration_sigma=cfg.integration_sigma,
            gravity=cfg.gravity,
            gap_inflation=cfg.gap_noise_inflation,
            interval_noise_weight=cfg.interval_noise_weight,
            inflation_threshold=cfg.noise_inflation_threshold,
            max_inflation=cfg.max_noise_inflation,
            interval_noise_per_axis=cfg.interval_noise_per_axis,
        )

    def scaled(self, gyro: float, acc: float) -> ImuNoise:
        """The white-noise densities multiplied (random walks unchanged)."""
        return replace(self, gyro_sigma=self.gyro_sigma * gyro, acc_sigma=self.acc_sigma * acc)

    def inflation(
        self, ratios: tuple[float, float] | None, weight: float = 1.0
    ) -> tuple[float, float]:
        """(gyro, acc) factors for measured noise ``ratios``: ``weight`` times the ratio where
        the ratio exceeds ``inflation_threshold`` (at most ``max_inflation``), else 1."""
        if ratios is None:
            return 1.0, 1.0
        g, a = (
            min(max(weight * r, 1.0), self.max_inflation) if r > self.inflation_threshold else 1.0
            for r in ratios
        )
        return g, a

    def for_interval(self, buffer: ImuBuffer, t0_ns: int, t1_ns: int) -> ImuNoise:
        """The model for the samples in [t0, t1]: a multicopter's vibration grows with its rotor
        speed (EuRoC V1_02 in flight: ~30x gyro / ~60x acc its sensor.yaml, ~5x idling), so one
        density measured at rest under-weights nothing at rest and over-trusts every flying
        interval. Unchanged when ``interval_noise_weight`` is 0 or the samples are too few."""
        if self.interval_noise_weight <= 0.0:
            return self
        if self.interval_noise_per_axis:
            axes = measured_axis_ratios(buffer, t0_ns, t1_ns, self)
            if axes is None:
                return self
            w, th, cap = self.interval_noise_weight, self.inflation_threshold, self.max_inflation
            f = [np.where(r > th, np.clip(w * r, 1.0, cap), 1.0) for r in axes]
            if not (np.any(f[0] != 1.0) or np.any(f[1] != 1.0)):
                return self
            g3 = tuple(float(x) for x in f[0])
            a3 = tuple(float(x) for x in f[1])
            return replace(self, gyro_axes=g3, acc_axes=a3)  # type: ignore[arg-type]
        g, a = self.inflation(
            measured_noise_ratio(buffer, t0_ns, t1_ns, self), self.interval_noise_weight
        )
        return self if (g, a) == (1.0, 1.0) else self.scaled(g, a)

    def inflated(self) -> ImuNoise:
        """The noise model for an interval with an IMU gap (held samples are guesses)."""
        f = self.gap_inflation
        return replace(self, gyro_sigma=self.gyro_sigma * f, acc_sigma=self.acc_sigma * f)

    def preintegration_params(
        self, body_P_imu: np.ndarray | None = None
    ) -> gtsam.PreintegrationParams:
        """Every covariance set explicitly: GTSAM's defaults are the identity, not zero."""
        p = gtsam.PreintegrationParams.MakeSharedU(self.gravity)
        I3 = np.eye(3)
        p.setGyroscopeCovariance(np.diag((self.gyro_sigma * np.asarray(self.gyro_axes)) ** 2))
        p.setAccelerometerCovariance(np.diag((self.acc_sigma * np.asarray(self.acc_axes)) ** 2))
        p.setIntegrationCovariance(I3 * self.integration_sigma**2)
        if body_P_imu is not None and not np.allclose(body_P_imu, np.eye(4)):
            p.setBodyPSensor(gtsam.Pose3(body_P_imu))
        return p

    def bias_between_sigmas(self, dt: float) -> np.ndarray:
        """Random-walk sigmas of the bias change over ``dt`` seconds, ordered [acc, gyro]."""
        s = np.sqrt(max(dt, 1e-6))
        return np.r_[np.full(3, self.acc_rw * s), np.full(3, self.gyro_rw * s)]


class ImuBuffer:
    """Time-ordered IMU samples (ns stamps, acc, gyro) with interval integration and pruning."""

    def __init__(self) -> None:
        self._stamps = np.empty(0, dtype=np.int64)
        self._acc = np.empty((0, 3))
        self._gyro = np.empty((0, 3))

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def last_stamp_ns(self) -> int | None:
        return int(self._stamps[-1]) if len(self._stamps) else None

    def append(self, stamps_ns: np.ndarray, acc: np.ndarray, gyro: np.ndarray) -> np.ndarray:
        """Add samples newer than the last one (older or duplicate stamps are dropped).

        Returns each kept sample's spacing (seconds) to its predecessor, so that the caller can
        detect and record IMU gaps.
        """
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        if len(stamps_ns) == 0:
            return np.empty(0)
        keep = np.ones(len(stamps_ns), dtype=bool)
        if len(self._stamps):
            keep &= stamps_ns > self._stamps[-1]
        keep[1:] &= np.diff(stamps_ns) > 0
        prev = self._stamps[-1:] if len(self._stamps) else stamps_ns[keep][:1]
        self._stamps = np.r_[self._stamps, stamps_ns[keep]]
        self._acc = np.vstack([self._acc, np.asarray(acc, float)[keep]])
        self._gyro = np.vstack([self._gyro, np.asarray(gyro, float)[keep]])
        return np.diff(np.r_[prev, stamps_ns[keep]]) * 1e-9

    def shift(self, dt_ns: int) -> None:
        """Move every stamp by ``dt_ns`` (a new camera-IMU time offset)."""
        self._stamps = self._stamps + np.int64(dt_ns)

    def samples_after(self, t_ns: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (stamps, acc, gyro) of the samples stamped after ``t_ns`` (all if None),
        to hand to another buffer (the backend's) without sharing this one."""
        i = 0 if t_ns is None else int(np.searchsorted(self._stamps, t_ns, side="right"))
        return self._stamps[i:].copy(), self._acc[i:].copy(), self._gyro[i:].copy()

    def segments(self, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Piecewise-constant (acc, gyro, dt) covering [t0, t1] under zero-order hold.

        Before the first sample the first measurement is used; the last sample is held up to t1
        (that covers an IMU gap, whose length the caller records).
        """
        if t1_ns <= t0_ns or len(self._stamps) == 0:
            return np.empty((0, 3)), np.empty((0, 3)), np.empty(0)
        s = self._stamps
        i0 = max(int(np.searchsorted(s, t0_ns, side="right")) - 1, 0)
        i1 = int(np.searchsorted(s, t1_ns, side="left"))
        idx = np.arange(i0, max(i1, i0 + 1))
        starts = np.maximum(s[idx], t0_ns)
        ends = np.minimum(np.r_[s[idx[1:]], t1_ns], t1_ns)
        starts[0] = t0_ns
        dt = (ends - starts) * 1e-9
        ok = dt > 0
        return self._acc[idx][ok], self._gyro[idx][ok], dt[ok]

    def integrate(self, pim: gtsam.PreintegratedImuMeasurements, t0_ns: int, t1_ns: int) -> None:
        """Add the measurements over [t0, t1] to ``pim``.

        A sample held across a gap is integrated in steps of at most MAX_STEP_S: one long step
        would make the position and velocity noise perfectly correlated (a singular covariance,
        hence an indeterminate system), while many steps accumulate it like real samples would.
        """
        for a, w, d in zip(*self.segments(t0_ns, t1_ns), strict=True):
            integrate_segment(pim, a, w, float(d))

    def mean_and_var(
        self, t0_ns: int, t1_ns: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """Mean and variance of acc and gyro of the samples stamped in [t0, t1], and their count."""
        m = (self._stamps >= t0_ns) & (self._stamps <= t1_ns)
        a, w = self._acc[m], self._gyro[m]
        if len(a) == 0:
            z = np.zeros(3)
            return z, z, z, z, 0
        return a.mean(0), a.var(0), w.mean(0), w.var(0), int(m.sum())

    def samples_between(self, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps, acc, gyro) of the samples stamped in [t0, t1]."""
        m = (self._stamps >= t0_ns) & (self._stamps <= t1_ns)
        return self._stamps[m], self._acc[m], self._gyro[m]

    def prune_before(self, t_ns: int) -> None:
        """Forget samples no longer needed (keep the one holding at ``t_ns``): memory stays flat."""
        i = max(int(np.searchsorted(self._stamps, t_ns, side="right")) - 1, 0)
        if i > 0:
            self._stamps = self._stamps[i:]
            self._acc = self._acc[i:]
            self._gyro = self._gyro[i:]


def integrate_segment(
    pim: gtsam.PreintegratedImuMeasurements, acc: np.ndarray, gyro: np.ndarray, dt: float
) -> None:
    """One held sample (a :meth:`ImuBuffer.segments` piece) into ``pim``, in steps of at most
    MAX_STEP_S (see :meth:`ImuBuffer.integrate`)."""
    n = max(int(np.ceil(dt / MAX_STEP_S - 1e-9)), 1)
    for _ in range(n):
        pim.integrateMeasurement(acc, gyro, dt / n)


def measured_noise_ratio(
    buffer: ImuBuffer, t0_ns: int, t1_ns: int, noise: ImuNoise
) -> tuple[float, float] | None:
    """How much noisier than its model the IMU is over a window: (gyro, acc) ratios of the
    measured white-noise density to the model's, the noisiest axis of each; None when the
    window holds too few samples.

    A datasheet density is a floor: on a multicopter the rotors shake the sensor (EuRoC's
    ADIS16448 at rest with its rotors on is 3-6x noisier than its sensor.yaml). Second
    differences cancel the slow part of the signal (gravity, bias, smooth motion) and leave
    the white noise, whose sample std is sqrt(6) * density * sqrt(rate); the std is the
    robust one (1.4826 MAD), so that a bump does not count as noise.
    """
    axes = measured_axis_ratios(buffer, t0_ns, t1_ns, noise)
    return None if axes is None else (float(axes[0].max()), float(axes[1].max()))


def measured_axis_ratios(
    buffer: ImuBuffer, t0_ns: int, t1_ns: int, noise: ImuNoise
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per axis (gyro (3,), acc (3,)) what :func:`measured_noise_ratio` takes the maximum of."""
    stamps, acc, gyro = buffer.samples_between(t0_ns, t1_ns)
    if len(stamps) < MIN_NOISE_SAMPLES:
        return None
    rate = 1e9 / float(np.median(np.diff(stamps)))

    def density(x: np.ndarray) -> np.ndarray:
        d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
        mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
        return np.asarray(1.4826 * mad / np.sqrt(6.0 * rate))

    return density(gyro) / noise.gyro_sigma, density(acc) / noise.acc_sigma


def gyro_rotation(buffer: ImuBuffer, t0_ns: int, t1_ns: int, gyro_bias: np.ndarray) -> np.ndarray:
    """Body rotation R_{b(t0) b(t1)} from bias-corrected gyro integration (for KLT prediction)."""
    _, gyro, dt = buffer.segments(t0_ns, t1_ns)
    R = np.eye(3)
    if len(dt) == 0:
        return R
    for D in so3_exp((gyro - gyro_bias) * dt[:, None]):
        R = R @ D
    return R
