"""SemanticKITTI calib.txt: parsing, the P = K [I | t] split, hand-computed pixels, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcps_prep.acpa import align_camera
from lcps_prep.errors import PrepError
from lcps_prep.semantickitti import read_calib

K = np.array([[100.0, 0.0, 60.0], [0.0, 100.0, 20.0], [0.0, 0.0, 1.0]])
T2 = np.array([0.5, -0.1, 0.2])     # camera 2 offset from cam0 (a baseline plus a small shift)
T3 = np.array([-0.25, 0.0, 0.0])
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])  # velodyne x fwd, z up -> cam z fwd, y down


def _line(key: str, m: np.ndarray) -> str:
    return f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m, dtype=np.float64).reshape(-1))


def write_calib(path: Path, lines: list[str] | None = None) -> Path:
    """A calib.txt with P0 = P1 = K [I | 0], P2 = K [I | T2], P3 = K [I | T3] and TR (or the given lines)."""
    if lines is None:
        p0 = np.hstack([K, np.zeros((3, 1))])
        lines = [_line("P0", p0), _line("P1", p0), _line("P2", np.hstack([K, (K @ T2)[:, None]])),
                 _line("P3", np.hstack([K, (K @ T3)[:, None]])), _line("Tr", TR)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_hand_computed_pixel_in_image_2(tmp_path: Path) -> None:
    calib = read_calib(write_calib(tmp_path / "calib.txt"))
    p = np.array([[10.27, -1.0, 0.08]])
    # By hand: cam0 = (-y, -z - 0.08, x - 0.27) = (1, -0.16, 10); P2 @ [cam0; 1] = (100 + 600 + 62, -16 + 200 - 6, 10 + 0.2)
    # since K @ T2 = (50 + 12, -10 + 4, 0.2). So u = 762 / 10.2, v = 178 / 10.2, depth 10.2.
    assert np.allclose(K @ T2, (62.0, -6.0, 0.2))
    cam = calib.cam_from_velo("image_2")
    assert np.allclose(cam @ np.append(p[0], 1.0), (1.5, -0.26, 10.2, 1.0), atol=1e-12)
    assert np.array_equal(calib.intrinsics("image_2"), K)
    pairs = align_camera(p, cam, calib.intrinsics("image_2"), 128, 40, min_depth=0.0)
    assert pairs.point_index.tolist() == [0]
    assert np.allclose(pairs.uv[0], (762.0 / 10.2, 178.0 / 10.2), atol=1e-9)
    assert pairs.depth[0] == pytest.approx(10.2, abs=1e-12)


def test_right_camera_baseline_shifts_u_only(tmp_path: Path) -> None:
    calib = read_calib(write_calib(tmp_path / "calib.txt"))
    p = np.array([[10.27, -1.0, 0.08]])
    pairs = align_camera(p, calib.cam_from_velo("image_3"), calib.intrinsics("image_3"), 128, 40, min_depth=0.0)
    # cam3 = cam0 + (-0.25, 0, 0) = (0.75, -0.16, 10): u = 60 + 7.5, v = 20 - 1.6.
    assert np.allclose(pairs.uv[0], (67.5, 18.4), atol=1e-9) and pairs.depth[0] == pytest.approx(10.0)


def test_decomposition_reproduces_p_times_tr_on_real_calib(realdata: Path) -> None:
    path = realdata / "semantickitti" / "dataset" / "sequences" / "00" / "calib.txt"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    calib = read_calib(path)
    pts = np.random.default_rng(0).uniform(-40.0, 40.0, (500, 4))
    pts[:, 3] = 1.0
    for cam, key in (("image_2", "P2"), ("image_3", "P3")):
        direct = calib.projections[key] @ calib.cam0_from_velo @ pts.T                 # P_j @ [Tr; 0001] @ p
        split = calib.intrinsics(cam) @ (calib.cam_from_velo(cam) @ pts.T)[:3]          # K_j @ (cam_from_lidar @ p)
        assert np.allclose(split, direct, rtol=0, atol=1e-9 * np.abs(direct).max())
    assert np.allclose(calib.projections["P2"][0], [718.856, 0.0, 607.1928, 45.38225])


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda ls: ls[:4], "lacks ['Tr']"),
        (lambda ls: [ls[0].rsplit(" ", 1)[0]] + ls[1:], ":1: P0 has 11 numbers, expected 12"),
        (lambda ls: ls[:2] + [ls[2].replace("1.000000000000e+02", "1.0e+O2", 1)] + ls[3:], ":3: P2 has the non-numeric value '1.0e+O2'"),
        (lambda ls: ls + [ls[1]], ":6: P1 appears again (first on line 2)"),
        (lambda ls: ls[:4] + [_line("Tr", 2.0 * TR)], ":5: Tr's 3x3 part is not a rotation"),
        (lambda ls: ["calibration of sequence 00"] + ls, ":1: expected 'KEY: 12 numbers'"),
        (lambda ls: ls[:4] + [_line("Tr", TR), _line("Tr_velo_to_cam", TR)], "has both Tr (line 5) and Tr_velo_to_cam (line 6)"),
        (lambda ls: [_line("P0", np.ones((3, 4)))] + ls[1:], ":1: P0 = "),
    ],
)
def test_bad_calib_names_file_and_line(tmp_path: Path, edit, message: str) -> None:
    good = write_calib(tmp_path / "good.txt").read_text().splitlines()
    path = write_calib(tmp_path / "calib.txt", edit(good))
    with pytest.raises(PrepError) as err:
        read_calib(path)
    assert message in str(err.value) and str(path) in str(err.value)


def test_missing_file_and_tolerated_extras(tmp_path: Path) -> None:
    with pytest.raises(PrepError, match="calibration file not found"):
        read_calib(tmp_path / "none.txt")
    lines = write_calib(tmp_path / "good.txt").read_text().splitlines()
    # Blank lines, an unknown key and the raw-dataset name of Tr are accepted.
    extra = [lines[0], "", "R0_rect: 1 0 0 0 1 0 0 0 1", *lines[1:4], lines[4].replace("Tr:", "Tr_velo_to_cam:")]
    calib = read_calib(write_calib(tmp_path / "calib.txt", extra))
    assert np.array_equal(calib.cam0_from_velo[:3], TR) and np.array_equal(calib.cam0_from_velo[3], (0, 0, 0, 1))
    with pytest.raises(PrepError, match="unknown KITTI camera 'image_9'"):
        calib.intrinsics("image_9")
