"""Writers for the EuRoC ASL layout (see ``chimera.io.euroc`` for the reader).

Text follows the real EuRoC files: ``%YAML:1.0`` sensor files with ``T_BS`` as an OpenCV-style
matrix, ``#``-headed CSVs with nanosecond stamps, floats at full precision. Outputs are
byte-for-byte reproducible: PNG encoding is deterministic and the ``.npz`` archive is written with
fixed zip timestamps.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from chimera.datasets.camera_model import CameraModel, ImuModel
from chimera.io.atomic import atomic_open, atomic_write_text

IMU_HEADER = (
    "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
    "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
)
GT_HEADER = (
    "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
    "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
    "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
    "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
)
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _matrix_yaml(T: np.ndarray) -> str:
    rows = [", ".join(repr(float(v)) for v in row) for row in np.asarray(T, dtype=float)]
    data = ",\n         ".join(rows)
    return f"T_BS:\n  cols: 4\n  rows: 4\n  data: [{data}]\n"


def camera_yaml(cam: CameraModel, sensor_type: str = "camera", comment: str = "") -> str:
    """sensor.yaml text for a camera-aligned stream (camera, depth or semantic image)."""
    fx, fy, cx, cy = (repr(float(v)) for v in cam.intrinsics)
    dist = ", ".join(repr(float(v)) for v in cam.distortion)
    return (
        "%YAML:1.0\n# General sensor definitions.\n"
        f"sensor_type: {sensor_type}\n"
        f"comment: '{(comment or cam.name).replace(chr(39), chr(39) * 2)}'\n\n"
        "# Sensor extrinsics wrt. the body-frame.\n"
        f"{_matrix_yaml(cam.T_BS)}\n"
        "# Camera specific definitions.\n"
        f"rate_hz: {cam.rate_hz:g}\nresolution: [{cam.width}, {cam.height}]\n"
        "camera_model: pinhole\n"
        f"intrinsics: [{fx}, {fy}, {cx}, {cy}] #fu, fv, cu, cv\n"
        "distortion_model: radial-tangential\n"
        f"distortion_coefficients: [{dist}]\n"
    )


def imu_yaml(imu: ImuModel, comment: str = "synthetic ADIS16448-like IMU") -> str:
    return (
        "%YAML:1.0\nsensor_type: imu\n"
        f"comment: {comment}\n\n"
        "# Sensor extrinsics wrt. the body-frame.\n"
        f"{_matrix_yaml(imu.T_BS)}"
        f"rate_hz: {imu.rate_hz:g}\n\n"
        "# inertial sensor noise model parameters (static)\n"
        f"gyroscope_noise_density: {imu.gyro_noise_density!r}     # [ rad / s / sqrt(Hz) ]\n"
        f"gyroscope_random_walk: {imu.gyro_random_walk!r}       # [ rad / s^2 / sqrt(Hz) ]\n"
        f"accelerometer_noise_density: {imu.acc_noise_density!r}  # [ m / s^2 / sqrt(Hz) ]\n"
        f"accelerometer_random_walk: {imu.acc_random_walk!r}  # [ m / s^3 / sqrt(Hz) ]\n"
    )


def ground_truth_yaml() -> str:
    return (
        "%YAML:1.0\nsensor_type: visual-inertial\n"
        "comment: exact ground truth of the synthetic trajectory (body = IMU frame)\n\n"
        f"{_matrix_yaml(np.eye(4))}"
    )


def body_yaml(comment: str) -> str:
    return f"%YAML:1.0\ncomment: {comment}\n"


def _format_rows(stamps_ns: np.ndarray, values: np.ndarray) -> str:
    lines = [
        f"{int(s)}," + ",".join(repr(float(v) + 0.0) for v in row)  # + 0.0: no "-0.0"
        for s, row in zip(stamps_ns, values, strict=True)
    ]
    return "\n".join(lines) + "\n"


def write_imu_csv(path: Path, stamps_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray) -> None:
    """imu0/data.csv: gyro (w) columns before accelerometer (a) columns, as in EuRoC."""
    atomic_write_text(path, IMU_HEADER + "\n" + _format_rows(stamps_ns, np.hstack([gyro, acc])))


def write_ground_truth_csv(
    path: Path,
    stamps_ns: np.ndarray,
    positions: np.ndarray,
    quats_wxyz: np.ndarray,
    velocities: np.ndarray,
    gyro_bias: np.ndarray,
    acc_bias: np.ndarray,
) -> None:
    """The full 17-column state_groundtruth_estimate0/data.csv."""
    values = np.hstack([positions, quats_wxyz, velocities, gyro_bias, acc_bias])
    atomic_write_text(path, GT_HEADER + "\n" + _format_rows(stamps_ns, values))


def write_image_csv(path: Path, stamps_ns: Sequence[int]) -> None:
    rows = "".join(f"{int(s)},{int(s)}.png\n" for s in stamps_ns)
    atomic_write_text(path, "#timestamp [ns],filename\n" + rows)


def write_labels_csv(path: Path, labels: Sequence[tuple[int, str, tuple[int, int, int]]]) -> None:
    rows = "".join(f"{i},{name},{r},{g},{b}\n" for i, name, (r, g, b) in labels)
    atomic_write_text(path, "id,name,red,green,blue\n" + rows)


def write_npz(path: Path, **arrays: np.ndarray) -> None:
    """Uncompressed ``.npz`` with fixed zip timestamps, so equal arrays give equal bytes."""
    with atomic_open(path, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH), buf.getvalue())


def depth_to_png16(depth_m: np.ndarray) -> np.ndarray:
    """Metres → uint16 millimetres; no hit (0) and out-of-range depths become 0."""
    mm = np.rint(depth_m * 1000.0)
    mm[(mm <= 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def write_png(path: Path, image: np.ndarray, kind: str = "gray") -> None:
    """Fast, deterministic PNG with zlib settings tuned per content (measured on synthetic data).

    Noisy grey images gain nothing from LZ matching (Huffman only: faster and smaller than
    level 1); smooth depth compresses best with the 'up' filter; label images are runs.
    """
    import cv2

    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    params += {
        "gray": [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY],
        "depth": [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP],
        "labels": [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE],
    }[kind]
    ok, buf = cv2.imencode(".png", image, params)
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    path.write_bytes(buf.tobytes())
