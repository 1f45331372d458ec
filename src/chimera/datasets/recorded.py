"""Recorded motion and IMU (semi-real sequences): real EuRoC samples, rendered cameras.

The IMU rows are kept as the source's text so that the written ``imu0/data.csv`` is
byte-identical to the source over the covered span; the ground truth keeps every column's text
except the positions, which are shifted into the rendered scene. Camera stamps are every 10th
IMU stamp, as the VI-sensor triggers its cameras.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chimera.core.geometry import make_pose, quat_wxyz_to_matrix, so3_exp, so3_log
from chimera.errors import DataError
from chimera.io.csv_table import read_numeric_csv
from chimera.io.euroc import read_euroc_ground_truth


@dataclass(frozen=True)
class RecordedRows:
    """Rows of a EuRoC CSV file: integer stamps and each data row's exact source text."""

    path: Path
    header: list[str]  # comment lines before the first row, verbatim
    stamps_ns: np.ndarray
    lines: list[str]  # data rows without their line ending


def _rows(path: Path, columns: int | tuple[int, ...], what: str) -> RecordedRows:
    table = read_numeric_csv(path, columns, what)
    text = path.read_text().splitlines()
    first = int(table.line_numbers[0]) if len(table) else len(text) + 1
    header = [line for line in text[: first - 1] if line.startswith("#")]
    lines = [text[n - 1].strip() for n in table.line_numbers]
    if len(table) < 2 or np.any(np.diff(table.stamps_ns) <= 0):
        raise DataError("needs at least two rows with strictly increasing timestamps", path)
    return RecordedRows(path, header, table.stamps_ns, lines)


class RecordedMotion:
    """Body poses of a 17-column EuRoC ground truth, interpolated at any stamp inside it.

    Positions are linear and rotations slerped between the two neighbouring rows; ``offset`` is
    added to every position (the path shifted into a scene).
    """

    def __init__(self, path: str | Path, offset: np.ndarray | None = None):
        self.path = Path(path)
        gt = read_euroc_ground_truth(self.path)
        if gt.velocities is None:
            raise DataError("needs the 17-column EuRoC ground truth (p, q, v, bw, ba)", self.path)
        self.rows = _rows(self.path, 17, "timestamp, p xyz, q wxyz, v xyz, bw xyz, ba xyz")
        self.stamps_ns = gt.stamps_ns
        self.positions = gt.positions
        self.rotations = quat_wxyz_to_matrix(gt.quats_wxyz)
        self.velocities = gt.velocities
        self.offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)

    def shifted(self, offset: np.ndarray) -> RecordedMotion:
        """The same recording with its positions moved by ``offset``."""
        out = copy.copy(self)
        out.offset = np.asarray(offset, dtype=float)
        return out

    def poses_at(self, stamps_ns: np.ndarray) -> np.ndarray:
        """(N, 4, 4) T_world_body at ``stamps_ns`` (int64, inside the recording)."""
        s = np.asarray(stamps_ns, dtype=np.int64)
        if s.min() < self.stamps_ns[0] or s.max() > self.stamps_ns[-1]:
            raise DataError("stamp outside the recorded ground truth", self.path)
        i = np.clip(
            np.searchsorted(self.stamps_ns, s, side="right") - 1, 0, len(self.stamps_ns) - 2
        )
        t0, t1 = self.stamps_ns[i], self.stamps_ns[i + 1]
        a = ((s - t0).astype(float) / (t1 - t0).astype(float))[:, None]
        p = (1.0 - a) * self.positions[i] + a * self.positions[i + 1] + self.offset
        R0 = self.rotations[i]
        dR = np.swapaxes(R0, 1, 2) @ self.rotations[i + 1]
        R = R0 @ so3_exp(so3_log(dR) * a)
        return make_pose(R, p)

    def ground_truth_lines(self, first_ns: int, last_ns: int) -> list[str]:
        """Source rows with stamps in [first_ns, last_ns]: positions shifted, the rest verbatim."""
        keep = (self.stamps_ns >= first_ns) & (self.stamps_ns <= last_ns)
        out = []
        for k in np.flatnonzero(keep):
            fields = self.rows.lines[k].split(",")
            pos = self.positions[k] + self.offset
            fields[1:4] = [repr(float(v) + 0.0) for v in pos]
            out.append(",".join(f.strip() for f in fields))
        return out


def read_recorded_imu(path: str | Path) -> RecordedRows:
    """imu0/data.csv rows (stamp, w xyz, a xyz) with their exact text."""
    return _rows(Path(path), 7, "timestamp, w xyz, a xyz")


def covered_imu_span(
    imu: RecordedRows, motion: RecordedMotion, duration: float | None, frame_every: int = 10
) -> tuple[slice, np.ndarray]:
    """IMU rows inside the ground truth (first ``duration`` s) and the camera stamps on them.

    Camera stamps are every ``frame_every``-th IMU stamp from the first covered one.
    """
    s = imu.stamps_ns
    inside = np.flatnonzero((s >= motion.stamps_ns[0]) & (s <= motion.stamps_ns[-1]))
    if len(inside) < frame_every + 1:
        raise DataError(
            f"the IMU overlaps the ground truth {motion.path} in fewer than "
            f"{frame_every + 1} samples",
            imu.path,
        )
    lo, hi = int(inside[0]), int(inside[-1]) + 1
    if duration is not None:
        hi = min(hi, int(np.searchsorted(s, s[lo] + round(duration * 1e9), side="right")))
    span = slice(lo, hi)
    return span, s[span][::frame_every]
