"""EuRoC ASL dataset reader with strict validation and lazy image loading.

Layout (``ROOT/mav0/...``): ``cam0``, ``cam1`` (data.csv, sensor.yaml, data/<ns>.png), ``imu0``
(data.csv, sensor.yaml), optional ``state_groundtruth_estimate0`` (17 or 8 columns), optional
cam0-aligned ``depth0`` (16-bit PNG, millimetres) and ``semantic0`` (8-bit label ids), and optional
``ROOT/semantics/{labels.csv, gt_labeled_points.npz}``.

Malformed files are fatal (:class:`DataError`, one line per problem, naming file and line);
inconsistencies that still leave usable data (a cam0 frame without its cam1 partner, a listed
PNG that does not exist, depth without a camera frame) are reported in ``problems`` and the
affected frames skipped.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TypeVar

import numpy as np

from chimera.core.trajectory import Trajectory
from chimera.errors import DataError
from chimera.io.csv_table import CsvTable, read_filename_csv, read_numeric_csv
from chimera.io.gt_points import read_gt_points
from chimera.io.limits import LIMITS, shorten
from chimera.io.safe_open import png_size, read_bytes, read_text
from chimera.io.sensor_yaml import (
    CameraCalibration,
    ImuCalibration,
    read_camera_yaml,
    read_imu_yaml,
)
from chimera.io.tokens import data_lines

_T = TypeVar("_T")

GT_FOLDER = "state_groundtruth_estimate0"
DEPTH_MM_TO_M = 1e-3
#: cam1/depth/semantic stamps within this of a cam0 stamp belong to the same frame. EuRoC's
#: cameras are hardware-triggered (identical stamps); the slack absorbs other writers' jitter.
DEFAULT_SYNC_TOLERANCE_NS = 1_000_000
#: A jump between IMU stamps longer than this many nominal periods is reported as a gap.
IMU_GAP_PERIODS = 2.5
#: Per kind of non-fatal problem, how many individual lines to list before summarizing.
MAX_LISTED_PROBLEMS = 5


def ns_to_seconds(stamps_ns: np.ndarray | int) -> np.ndarray:
    """Nanoseconds → seconds, splitting off whole seconds first to keep sub-microsecond detail."""
    s = np.asarray(stamps_ns, dtype=np.int64)
    return (s // 1_000_000_000).astype(float) + (s % 1_000_000_000).astype(float) * 1e-9


@dataclass(frozen=True)
class GroundTruth:
    """Body (IMU) states in the world frame; velocity and biases only in 17-column files."""

    stamps_ns: np.ndarray  # (G,) int64
    positions: np.ndarray  # (G, 3)
    quats_wxyz: np.ndarray  # (G, 4), unit
    velocities: np.ndarray | None = None  # (G, 3)
    gyro_bias: np.ndarray | None = None  # (G, 3)
    acc_bias: np.ndarray | None = None  # (G, 3)

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def trajectory(self) -> Trajectory:
        return Trajectory(ns_to_seconds(self.stamps_ns), self.positions, self.quats_wxyz)


def read_euroc_ground_truth(path: str | Path) -> GroundTruth:
    """Read ``state_groundtruth_estimate0/data.csv`` (17 columns, or the first 8)."""
    table = read_numeric_csv(
        path, (17, 8), "timestamp, p xyz, q wxyz[, v xyz, gyro bias xyz, acc bias xyz]"
    )
    v = table.columns
    q = v[:, 3:7]
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 0.1)
    if bad.size:
        raise DataError(
            f"quaternion norm {norms[bad[0]]:.6g} is not ~1 (columns must be q_w, q_x, q_y, q_z)",
            table.path,
            int(table.line_numbers[bad[0]]),
        )
    full = v.shape[1] == 16
    return GroundTruth(
        stamps_ns=table.stamps_ns,
        positions=v[:, 0:3].copy(),
        quats_wxyz=q / norms[:, None],
        velocities=v[:, 7:10].copy() if full else None,
        gyro_bias=v[:, 10:13].copy() if full else None,
        acc_bias=v[:, 13:16].copy() if full else None,
    )


def _read_imu_table(path: str | Path) -> CsvTable:
    return read_numeric_csv(path, 7, "timestamp, w xyz, a xyz")


def read_euroc_imu(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read ``imu0/data.csv`` → (stamps_ns (M,), gyro (M,3) rad/s, acc (M,3) m/s²)."""
    table = _read_imu_table(path)
    return table.stamps_ns, table.columns[:, 0:3].copy(), table.columns[:, 3:6].copy()


@dataclass(frozen=True)
class LabelTable:
    """Semantic classes: ``ids`` (L,), ``names``, ``colors`` (L,3) uint8; id 0 is void/unknown."""

    ids: np.ndarray
    names: list[str]
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def name_of(self, label_id: int) -> str:
        hits = np.flatnonzero(self.ids == label_id)
        return self.names[int(hits[0])] if hits.size else f"unknown({label_id})"

    def color_lut(self) -> np.ndarray:
        """(256, 3) uint8 colour per label id (grey for ids not in the table), for rendering."""
        lut = np.full((256, 3), 128, dtype=np.uint8)
        lut[self.ids] = self.colors
        return lut


def read_labels_csv(path: str | Path) -> LabelTable:
    """Read ``semantics/labels.csv``: ``id,name,red,green,blue`` (an optional header line)."""
    path = Path(path)
    ids: list[int] = []
    names: list[str] = []
    colors: list[list[int]] = []
    for lineno, line in data_lines(read_text(path)):
        parts = [p.strip() for p in line.split(",")]
        if len(parts) != 5:
            raise DataError(
                f"expected 5 columns (id,name,red,green,blue), got {len(parts)}", path, lineno
            )
        if not ids and parts[0].lower() == "id":
            continue
        if not all(p.isascii() and p.isdigit() and len(p) <= 3 for p in (parts[0], *parts[2:])):
            raise DataError("id and colour must be integers in 0..255", path, lineno)
        nums = [int(parts[0]), *(int(p) for p in parts[2:])]
        if len(parts[1]) > LIMITS.max_name_chars:
            raise DataError(
                f"label name longer than {LIMITS.max_name_chars} characters", path, lineno
            )
        if not all(0 <= n <= 255 for n in nums):
            raise DataError("id and colour must be in 0..255", path, lineno)
        if nums[0] in ids:
            raise DataError(f"duplicate label id {nums[0]}", path, lineno)
        ids.append(nums[0])
        names.append(parts[1])
        colors.append(nums[1:])
    if not ids:
        raise DataError("no labels", path)
    return LabelTable(np.asarray(ids, dtype=np.int64), names, np.asarray(colors, dtype=np.uint8))


def _read_png(path: Path, flags: int, resolution: tuple[int, int]) -> np.ndarray:
    """Decode a PNG only after its header's size matches ``resolution`` (no decompression bomb:
    the pixel count is known before a byte is inflated)."""
    import cv2

    # OpenCV logs its own lines for a malformed PNG; the DataError below is the one line
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    data = read_bytes(path, LIMITS.max_binary_bytes)
    size = png_size(data)
    w, h = resolution
    if size is None:
        raise DataError("unreadable image (not a PNG file)", path)
    if size[0] * size[1] > LIMITS.max_image_pixels:
        raise DataError(
            f"image is {size[0]}x{size[1]}, more than the limit of "
            f"{LIMITS.max_image_pixels} pixels",
            path,
        )
    if size != (w, h):
        raise DataError(f"image is {size[0]}x{size[1]}, sensor.yaml says {w}x{h}", path)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as e:
        raise DataError(f"unreadable image ({shorten(str(e).strip(), 80)})", path) from None
    if img is None:
        raise DataError("unreadable image (not a valid PNG?)", path)
    if img.shape[:2] != (h, w):
        raise DataError(f"image is {img.shape[1]}x{img.shape[0]}, sensor.yaml says {w}x{h}", path)
    return img


def load_gray_image(path: Path, resolution: tuple[int, int]) -> np.ndarray:
    """A camera image as (H, W) uint8."""
    import cv2

    return _read_png(path, cv2.IMREAD_GRAYSCALE, resolution)


def load_depth_image(path: Path, resolution: tuple[int, int]) -> np.ndarray:
    """A 16-bit millimetre depth PNG as (H, W) float32 metres, 0 = no hit."""
    import cv2

    img = _read_png(path, cv2.IMREAD_UNCHANGED, resolution)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DataError(f"depth must be a 1-channel 16-bit PNG, got {img.dtype} {img.shape}", path)
    return img.astype(np.float32) * np.float32(DEPTH_MM_TO_M)


def load_label_image(path: Path, resolution: tuple[int, int]) -> np.ndarray:
    """An 8-bit label-id PNG as (H, W) uint8."""
    import cv2

    img = _read_png(path, cv2.IMREAD_UNCHANGED, resolution)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise DataError(f"labels must be a 1-channel 8-bit PNG, got {img.dtype} {img.shape}", path)
    return img


class StereoFrame:
    """One synchronized stereo frame; images load from disk on first access and are cached."""

    def __init__(
        self,
        index: int,
        stamp_ns: int,
        paths: dict[str, Path | None],
        resolution: tuple[int, int],
        imu_stamps_ns: np.ndarray,
        imu_gyro: np.ndarray,
        imu_acc: np.ndarray,
    ):
        self.index = index
        self.stamp_ns = stamp_ns
        self.t = float(ns_to_seconds(stamp_ns))
        self.paths = paths
        self.resolution = resolution
        self.imu_stamps_ns = imu_stamps_ns
        self.imu_gyro = imu_gyro
        self.imu_acc = imu_acc
        #: what a consumer computed from the images ahead of use (the VIO's rectified left)
        self.prepared: object | None = None

    def __repr__(self) -> str:
        n = len(self.imu_stamps_ns)
        return f"StereoFrame(index={self.index}, stamp_ns={self.stamp_ns}, imu_samples={n})"

    @cached_property
    def left(self) -> np.ndarray:
        return load_gray_image(self.paths["cam0"], self.resolution)  # type: ignore[arg-type]

    @cached_property
    def right(self) -> np.ndarray:
        return load_gray_image(self.paths["cam1"], self.resolution)  # type: ignore[arg-type]

    @property
    def right_listed(self) -> bool:
        """The dataset lists a right image for this frame (decoded only when ``right`` is read,
        which may still fail)."""
        return self.paths.get("cam1") is not None

    @cached_property
    def depth(self) -> np.ndarray | None:
        p = self.paths.get("depth0")
        return None if p is None else load_depth_image(p, self.resolution)

    @cached_property
    def semantic(self) -> np.ndarray | None:
        p = self.paths.get("semantic0")
        return None if p is None else load_label_image(p, self.resolution)


def match_stamps(a: np.ndarray, b: np.ndarray, tol_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of mutually nearest stamps of sorted ``a`` and ``b`` within ``tol_ns``."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)

    def nearest(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        j = np.clip(np.searchsorted(y, x), 1, len(y) - 1) if len(y) > 1 else np.zeros(len(x), int)
        if len(y) == 1:
            return j
        left_closer = np.abs(x - y[j - 1]) <= np.abs(y[j] - x)
        return np.where(left_closer, j - 1, j)

    ib = nearest(a, b)
    ia_back = nearest(b, a)
    ok = (np.abs(a - b[ib]) <= tol_ns) & (ia_back[ib] == np.arange(len(a)))
    ia = np.flatnonzero(ok)
    return ia, ib[ia]


class _Problems:
    """Non-fatal problems, one line each, with long runs of one kind summarized."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def add(self, kind_lines: list[str], summary: str) -> None:
        self.lines.extend(kind_lines[:MAX_LISTED_PROBLEMS])
        if len(kind_lines) > MAX_LISTED_PROBLEMS:
            self.lines.append(f"... and {len(kind_lines) - MAX_LISTED_PROBLEMS} more: {summary}")


def _where(table: CsvTable, i: int) -> str:
    return f"{table.path}:{int(table.line_numbers[i])}"


@dataclass(frozen=True)
class _ImageStream:
    """One image folder: its listed frames and which of them have an existing PNG."""

    name: str
    table: CsvTable
    paths: list[Path]
    present: np.ndarray  # (N,) bool

    @property
    def stamps_ns(self) -> np.ndarray:
        return self.table.stamps_ns


def _open_image_stream(folder: Path, problems: _Problems, dataset_root: Path) -> _ImageStream:
    table = read_filename_csv(folder / "data.csv")
    data_dir = folder / "data"
    if not data_dir.is_dir():
        raise DataError("missing image folder", data_dir)
    # one directory read tells which names exist and which are symlinks (no stat per image)
    with os.scandir(data_dir) as entries:
        listing = {e.name: e.is_symlink() for e in entries}
    paths = [data_dir / str(n) for n in table.columns]
    root = dataset_root.resolve()
    present = np.zeros(len(paths), dtype=bool)
    missing: list[str] = []
    outside: list[str] = []
    for i, (n, p) in enumerate(zip(table.columns, paths, strict=True)):
        name = str(n)
        if "/" not in name and "\\" not in name and name not in ("..", "."):
            if name not in listing:
                missing.append(f"{_where(table, i)}: image data/{name} does not exist")
                continue
            if not listing[name]:
                present[i] = True
                continue
        if not _inside(p, root):
            outside.append(f"{_where(table, i)}: image {name!r} is outside the dataset folder")
        elif not p.is_file():
            missing.append(f"{_where(table, i)}: image {name!r} does not exist")
        else:
            present[i] = True
    problems.add(
        [f"{m} (frame skipped)" for m in missing],
        f"{folder.name} images listed in data.csv do not exist (frames skipped)",
    )
    problems.add(
        [f"{m} (refused, frame skipped)" for m in outside],
        f"{folder.name} images outside the dataset (frames skipped)",
    )
    return _ImageStream(folder.name, table, paths, present)


def _inside(path: Path, root: Path) -> bool:
    """Whether ``path`` (symlinks and ``..`` resolved) lies inside ``root``."""
    try:
        return path.resolve().is_relative_to(root)
    except (OSError, RuntimeError):  # a symlink loop
        return False


class EurocDataset:
    """A validated EuRoC ASL dataset; ``len(ds)`` stereo frames, iterated in time order."""

    def __init__(self, root: str | Path, sync_tolerance_ns: int = DEFAULT_SYNC_TOLERANCE_NS):
        """Load and validate ``root`` (the folder holding ``mav0/``; ``mav0`` itself is accepted).

        Raises :class:`DataError` listing every fatal problem; non-fatal ones go to ``problems``.
        """
        self._load(Path(root), sync_tolerance_ns)

    @classmethod
    def open(
        cls, root: str | Path, sync_tolerance_ns: int = DEFAULT_SYNC_TOLERANCE_NS
    ) -> EurocDataset:
        return cls(root, sync_tolerance_ns)

    # -- loading --------------------------------------------------------------------------

    def _load(self, root: Path, tol_ns: int) -> None:
        if not (root / "mav0").is_dir() and root.name == "mav0" and (root / "cam0").is_dir():
            root = root.parent
        self.root = root
        mav0 = root / "mav0"
        if not root.exists():
            raise DataError("dataset folder not found", root)
        if not mav0.is_dir():
            raise DataError("missing folder mav0/ (expected an EuRoC ASL dataset root)", root)

        errors: list[DataError] = []
        problems = _Problems()

        def attempt(fn: Callable[..., _T], *args: object) -> _T | None:
            """Run one reader, collecting its error so that every fatal problem is reported."""
            try:
                return fn(*args)
            except DataError as e:
                errors.append(e)
                return None

        for name in ("cam0", "cam1", "imu0"):
            if not (mav0 / name).is_dir():
                errors.append(DataError(f"missing folder {name}/", mav0))
        cams: dict[str, CameraCalibration | None] = {}
        streams: dict[str, _ImageStream | None] = {}
        for name in ("cam0", "cam1"):
            if (mav0 / name).is_dir():
                cams[name] = attempt(read_camera_yaml, mav0 / name / "sensor.yaml")
                streams[name] = attempt(_open_image_stream, mav0 / name, problems, root)
        imu_cal = imu_data = None
        if (mav0 / "imu0").is_dir():
            imu_cal = attempt(read_imu_yaml, mav0 / "imu0" / "sensor.yaml")
            imu_data = attempt(_read_imu_table, mav0 / "imu0" / "data.csv")

        self.ground_truth: GroundTruth | None = None
        gt_csv = mav0 / GT_FOLDER / "data.csv"
        if gt_csv.is_file():
            self.ground_truth = attempt(read_euroc_ground_truth, gt_csv)
        elif (mav0 / GT_FOLDER).is_dir():
            problems.lines.append(f"{gt_csv}: file not found (no ground truth)")

        for name in ("depth0", "semantic0"):
            streams[name] = None
            if (mav0 / name).is_dir():
                if (mav0 / name / "data.csv").is_file():
                    streams[name] = attempt(_open_image_stream, mav0 / name, problems, root)
                else:
                    problems.lines.append(
                        f"{mav0 / name / 'data.csv'}: file not found ({name} ignored)"
                    )

        self.labels: LabelTable | None = None
        labels_csv = root / "semantics" / "labels.csv"
        if os.path.lexists(labels_csv):
            self.labels = attempt(read_labels_csv, labels_csv)
        elif (mav0 / "semantic0").is_dir():
            problems.lines.append(f"{labels_csv}: file not found (label names and colours unknown)")
        self._gt_points_path = root / "semantics" / "gt_labeled_points.npz"

        if errors:
            _raise_all(errors)
        cam0, cam1 = cams["cam0"], cams["cam1"]
        assert (
            cam0 is not None and cam1 is not None and imu_cal is not None and imu_data is not None
        )
        self.cam0: CameraCalibration = cam0
        self.cam1: CameraCalibration = cam1
        if self.cam0.resolution != self.cam1.resolution:
            raise DataError(
                f"cam0 is {self.cam0.resolution} but cam1 is {self.cam1.resolution}: "
                "stereo needs equal resolutions",
                mav0 / "cam1" / "sensor.yaml",
            )
        self.imu: ImuCalibration = imu_cal
        self.imu_stamps_ns = imu_data.stamps_ns
        self.imu_gyro = imu_data.columns[:, 0:3].copy()
        self.imu_acc = imu_data.columns[:, 3:6].copy()
        self._streams = streams
        self._pair_frames(streams, tol_ns, problems)
        self._check_imu(imu_data, problems)
        self.problems: list[str] = problems.lines

    def _pair_frames(
        self, streams: dict[str, _ImageStream | None], tol_ns: int, problems: _Problems
    ) -> None:
        s0, s1 = streams["cam0"], streams["cam1"]
        assert s0 is not None and s1 is not None
        for s in (s0, s1):
            if len(s.table) == 0:
                raise DataError("no frames listed", s.table.path)
        v0, v1 = np.flatnonzero(s0.present), np.flatnonzero(s1.present)
        m0, m1 = match_stamps(s0.stamps_ns[v0], s1.stamps_ns[v1], tol_ns)
        i0, i1 = v0[m0], v1[m1]
        for stream, valid, matched, other in ((s0, v0, i0, "cam1"), (s1, v1, i1, "cam0")):
            lost = np.setdiff1d(valid, matched)
            problems.add(
                [
                    f"{_where(stream.table, i)}: {stream.name} frame {int(stream.stamps_ns[i])} "
                    f"has no {other} frame (skipped)"
                    for i in lost
                ],
                f"{stream.name} frames without a {other} partner (skipped)",
            )
        if len(i0) == 0:
            raise DataError(
                "no stereo pairs: no cam0 frame has a cam1 frame with the same timestamp",
                s0.table.path,
            )
        self.stereo_stamps_ns: np.ndarray = s0.stamps_ns[i0]
        self._paths: dict[str, list[Path | None]] = {
            "cam0": [s0.paths[i] for i in i0],
            "cam1": [s1.paths[i] for i in i1],
        }
        for name in ("depth0", "semantic0"):
            self._paths[name] = self._align_to_cam0(streams[name], tol_ns, problems)

    def _align_to_cam0(
        self, stream: _ImageStream | None, tol_ns: int, problems: _Problems
    ) -> list[Path | None]:
        """Per stereo frame, the cam0-aligned image of ``stream`` (None where it has none)."""
        k = len(self.stereo_stamps_ns)
        if stream is None:
            return [None] * k
        valid = np.flatnonzero(stream.present)
        mk, ms = match_stamps(self.stereo_stamps_ns, stream.stamps_ns[valid], tol_ns)
        out: list[Path | None] = [None] * k
        for a, b in zip(mk, valid[ms], strict=True):
            out[int(a)] = stream.paths[int(b)]
        extra = np.setdiff1d(valid, valid[ms])
        problems.add(
            [
                f"{_where(stream.table, i)}: {stream.name} image {int(stream.stamps_ns[i])} "
                "matches no stereo frame (ignored)"
                for i in extra
            ],
            f"{stream.name} images matching no stereo frame (ignored)",
        )
        uncovered = k - len(mk)
        if uncovered:
            problems.lines.append(
                f"{stream.table.path}: {uncovered} of {k} stereo frames have no {stream.name} image"
            )
        return out

    def _check_imu(self, table: CsvTable, problems: _Problems) -> None:
        """Report frames outside the IMU's time span and gaps of dropped IMU samples."""
        imu, frames = table.stamps_ns, self.stereo_stamps_ns
        before = int(np.sum(frames < imu[0]))
        after = int(np.sum(frames > imu[-1]))
        if before:
            problems.lines.append(
                f"{table.path}: {before} stereo frames precede the first IMU sample"
            )
        if after:
            problems.lines.append(f"{table.path}: {after} stereo frames follow the last IMU sample")
        period_ns = 1e9 / self.imu.rate_hz
        gaps = np.flatnonzero(np.diff(imu) > IMU_GAP_PERIODS * period_ns)
        problems.add(
            [
                f"{_where(table, int(i) + 1)}: IMU gap of {(imu[i + 1] - imu[i]) * 1e-6:.1f} ms "
                f"({self.imu.rate_hz:g} Hz expected)"
                for i in gaps
            ],
            "IMU gaps",
        )

    # -- public interface ---------------------------------------------------------------

    @property
    def has_ground_truth(self) -> bool:
        return self.ground_truth is not None

    @property
    def has_depth(self) -> bool:
        return any(p is not None for p in self._paths["depth0"])

    @property
    def has_semantics(self) -> bool:
        return any(p is not None for p in self._paths["semantic0"])

    @property
    def cam0_stamps_ns(self) -> np.ndarray:
        """Every frame listed in cam0/data.csv (including ones skipped as problems)."""
        s = self._streams["cam0"]
        assert s is not None
        return s.stamps_ns

    @property
    def cam1_stamps_ns(self) -> np.ndarray:
        s = self._streams["cam1"]
        assert s is not None
        return s.stamps_ns

    def stream_size(self, name: str) -> int:
        """Rows listed in ``mav0/<name>/data.csv`` (0 when the optional folder is absent)."""
        s = self._streams.get(name)
        return 0 if s is None else len(s.table)

    @property
    def duration_s(self) -> float:
        """Time spanned by the stereo frames."""
        return float(self.stereo_stamps_ns[-1] - self.stereo_stamps_ns[0]) * 1e-9

    def gt_points(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Ground-truth labelled surface points (N,3) float64 and labels (N,) int64, if present."""
        path = self._gt_points_path
        if not os.path.lexists(path):
            return None
        return read_gt_points(path)

    def __len__(self) -> int:
        return len(self.stereo_stamps_ns)

    def frame(self, k: int) -> StereoFrame:
        """Frame ``k`` with the IMU samples in (previous frame stamp, this stamp]."""
        n = len(self)
        if not -n <= k < n:
            raise IndexError(f"frame {k} out of range (dataset has {n} stereo frames)")
        k %= n
        stamp = int(self.stereo_stamps_ns[k])
        hi = int(np.searchsorted(self.imu_stamps_ns, stamp, side="right"))
        lo = 0
        if k > 0:
            lo = int(
                np.searchsorted(self.imu_stamps_ns, self.stereo_stamps_ns[k - 1], side="right")
            )
        return StereoFrame(
            index=k,
            stamp_ns=stamp,
            paths={name: paths[k] for name, paths in self._paths.items()},
            resolution=self.cam0.resolution,
            imu_stamps_ns=self.imu_stamps_ns[lo:hi],
            imu_gyro=self.imu_gyro[lo:hi],
            imu_acc=self.imu_acc[lo:hi],
        )

    def __getitem__(self, k: int) -> StereoFrame:
        return self.frame(k)

    def __iter__(self) -> Iterator[StereoFrame]:
        for k in range(len(self)):
            yield self.frame(k)


def _raise_all(errors: list[DataError]) -> None:
    if len(errors) == 1:
        raise errors[0]
    combined = DataError("\n".join(str(e) for e in errors))
    combined.path, combined.line = errors[0].path, errors[0].line
    raise combined
