"""Hand-computed cases for the rigid transforms and the pinhole projection."""

from __future__ import annotations

import numpy as np
import pytest

from lcps_prep.acpa import align_camera, compose_cam_from_lidar
from lcps_prep.geometry import (
    apply_transform,
    invert_transform,
    project_pinhole,
    quaternion_rotation,
    transform_matrix,
)

S = np.sqrt(0.5)
K = np.array([[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]])
W, H = 1600, 900
# Camera looking along ego +x (x right = ego -y, y down = ego -z): the nuScenes CAM_FRONT rotation.
FRONT_Q = [0.5, -0.5, 0.5, -0.5]
FRONT_R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# Camera looking along ego +y (x right = ego +x, y down = ego -z): -90 degrees about x.
LEFT_Q = [S, -S, 0.0, 0.0]
LEFT_R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    return transform_matrix(rng.normal(0, 10, 3), rng.normal(0, 1, 4))


def test_identity():
    m = transform_matrix([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(m, np.eye(4))
    pts = np.array([[1.0, -2.0, 3.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(apply_transform(m, pts), pts)
    np.testing.assert_array_equal(invert_transform(m), np.eye(4))


def test_pure_translation():
    m = transform_matrix([1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    out = apply_transform(m, np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))
    np.testing.assert_allclose(out, [[1.0, 2.0, 3.0], [2.0, 3.0, 4.0]], atol=1e-15)
    back = apply_transform(invert_transform(m), out)
    np.testing.assert_allclose(back, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], atol=1e-15)


def test_yaw_90_degrees_turns_x_into_y():
    m = transform_matrix([1.0, 2.0, 3.0], [S, 0.0, 0.0, S])  # +90 degrees about z
    np.testing.assert_allclose(m[:3, :3], [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-15)
    out = apply_transform(m, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(out, [[1.0, 3.0, 3.0], [0.0, 2.0, 3.0], [1.0, 2.0, 4.0]], atol=1e-15)


def test_quaternion_is_normalised():
    np.testing.assert_allclose(quaternion_rotation([3.0 * S, 0.0, 0.0, 3.0 * S]), quaternion_rotation([S, 0.0, 0.0, S]), atol=1e-15)
    np.testing.assert_allclose(quaternion_rotation([2.0, 0.0, 0.0, 0.0]), np.eye(3), atol=1e-15)


def test_camera_rotations_match_hand_matrices():
    np.testing.assert_allclose(quaternion_rotation(FRONT_Q), FRONT_R, atol=1e-15)
    np.testing.assert_allclose(quaternion_rotation(LEFT_Q), LEFT_R, atol=1e-15)


def test_inverse_round_trip_and_composition_order():
    rng = np.random.default_rng(0)
    a_from_b, b_from_c = random_rigid(rng), random_rigid(rng)
    pts = rng.normal(0, 20, (50, 3))
    np.testing.assert_allclose(invert_transform(a_from_b) @ a_from_b, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(apply_transform(invert_transform(a_from_b), apply_transform(a_from_b, pts)), pts, atol=1e-12)
    np.testing.assert_allclose(
        apply_transform(a_from_b @ b_from_c, pts), apply_transform(a_from_b, apply_transform(b_from_c, pts)), atol=1e-12
    )


def test_project_pinhole_hand_values():
    uv, depth = project_pinhole(np.array([[1.0, 0.5, 10.0], [0.0, 0.0, 2.0]]), K)
    np.testing.assert_allclose(uv, [[900.0, 500.0], [800.0, 450.0]], atol=1e-12)  # u = 800 + 1000 * 1 / 10
    np.testing.assert_array_equal(depth, [10.0, 2.0])


def test_behind_camera_and_min_depth_points_are_dropped():
    # Each of the first three would land inside the image if depth were not checked.
    pts = np.array([
        [0.0, 0.0, -5.0],      # behind: projects to the principal point
        [1.0, 0.5, -10.0],     # behind: projects to (700, 400)
        [0.0, 0.0, 1.0],       # exactly min_depth: dropped (strict)
        [0.0, 0.0, 0.0],       # in the camera centre
        [0.0, 0.0, 1.0 + 1e-9],
        [1.0, 0.5, 10.0],
    ])
    pairs = align_camera(pts, np.eye(4), K, W, H, min_depth=1.0)
    np.testing.assert_array_equal(pairs.point_index, [4, 5])
    np.testing.assert_allclose(pairs.uv, [[800.0, 450.0], [900.0, 500.0]], atol=1e-9)


def test_image_bounds_are_inclusive_pixel_centres():
    k = np.array([[2.0, 0.0, 800.0], [0.0, 2.0, 450.0], [0.0, 0.0, 1.0]])  # u = 800 + x at z = 2, exact
    pts = np.array([
        [-800.0, 0.0, 2.0], [799.0, 0.0, 2.0], [0.0, -450.0, 2.0], [0.0, 449.0, 2.0],   # u=0, u=W-1, v=0, v=H-1
        [-800.5, 0.0, 2.0], [799.5, 0.0, 2.0], [0.0, -450.5, 2.0], [0.0, 449.5, 2.0],   # half a pixel out
    ])
    pairs = align_camera(pts, np.eye(4), k, W, H)
    np.testing.assert_array_equal(pairs.point_index, [0, 1, 2, 3])


def _moving_ego(v: float, dt: float, ego_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_lidar with and without compensation; LiDAR = ego frame, ego at the origin at t1."""
    ego_from_lidar = np.eye(4)
    global_from_ego_t1 = np.eye(4)
    global_from_ego_t2 = transform_matrix([v * dt, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    comp = compose_cam_from_lidar(ego_from_lidar, global_from_ego_t1, global_from_ego_t2, ego_from_cam, compensate=True)
    plain = compose_cam_from_lidar(ego_from_lidar, global_from_ego_t1, global_from_ego_t2, ego_from_cam, compensate=False)
    return comp, plain


def test_constant_speed_front_camera_shift_is_v_dt_along_depth():
    v, dt = 10.0, 0.04  # 0.4 m of ego motion between LiDAR (t1) and camera (t2 = t1 + dt)
    comp, plain = _moving_ego(v, dt, transform_matrix([1.5, 0.0, 1.5], FRONT_Q))
    p = np.array([[20.0, 2.0, 0.5]])
    # By hand: ego_t2 = (19.6, 2, 0.5); minus the camera origin (18.1, 2, -1); camera = (-y, -z, x).
    np.testing.assert_allclose(apply_transform(comp, p), [[-2.0, 1.0, 18.1]], atol=1e-12)
    np.testing.assert_allclose(apply_transform(plain, p), [[-2.0, 1.0, 18.5]], atol=1e-12)
    shift = apply_transform(comp, p) - apply_transform(plain, p)
    np.testing.assert_allclose(np.linalg.norm(shift), v * dt, atol=1e-12)
    a, b = align_camera(p, comp, K, W, H), align_camera(p, plain, K, W, H)
    # u = 800 - 2000 / z, v = 450 + 1000 / z
    np.testing.assert_allclose(a.uv, [[689.5027624309392, 505.2486187845304]], atol=1e-9)
    np.testing.assert_allclose(b.uv, [[691.8918918918919, 504.05405405405406]], atol=1e-9)
    np.testing.assert_allclose(a.uv - b.uv, [[-2.3891294609527, 1.1945647304763]], atol=1e-9)


def test_constant_speed_side_camera_shift_is_fx_v_dt_over_depth():
    v, dt = 10.0, 0.04
    comp, plain = _moving_ego(v, dt, transform_matrix([0.0, 1.0, 1.5], LEFT_Q))
    p = np.array([[5.0, 11.0, 1.5]])
    # By hand: camera = (x, -z, y) of (p - ego motion - camera origin): (4.6, 0, 10) vs (5, 0, 10).
    np.testing.assert_allclose(apply_transform(comp, p), [[4.6, 0.0, 10.0]], atol=1e-12)
    np.testing.assert_allclose(apply_transform(plain, p), [[5.0, 0.0, 10.0]], atol=1e-12)
    a, b = align_camera(p, comp, K, W, H), align_camera(p, plain, K, W, H)
    np.testing.assert_allclose(a.uv, [[1260.0, 450.0]], atol=1e-9)
    np.testing.assert_allclose(b.uv - a.uv, [[1000.0 * v * dt / 10.0, 0.0]], atol=1e-9)  # 40 px


@pytest.mark.parametrize(
    "q, fragment",
    [([np.nan, 0.0, 0.0, 1.0], "non-finite"), ([1.0, np.inf, 0.0, 0.0], "non-finite"),
     ([0.0, 0.0, 0.0, 0.0], "zero norm"), ([1.0, 0.0, 0.0], "4 numbers")],
)
def test_bad_quaternions_raise_with_context(q, fragment):
    with pytest.raises(ValueError, match=fragment) as info:
        transform_matrix([0.0, 0.0, 0.0], q, where="ego_pose 'abc'")
    assert "ego_pose 'abc'" in str(info.value)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="translation"):
        transform_matrix([0.0, np.nan, 0.0], [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        apply_transform(np.eye(4), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="not rigid"):
        invert_transform(np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        project_pinhole(np.ones((2, 3)), np.eye(4))


def test_functions_do_not_modify_inputs():
    rng = np.random.default_rng(1)
    t, q = rng.normal(size=3), rng.normal(size=4)
    m = random_rigid(rng)
    pts = rng.normal(0, 10, (20, 3))
    k = K.copy()
    inputs = [t, q, m, pts, k]
    before = [x.copy() for x in inputs]
    for x in inputs:
        x.flags.writeable = False  # an in-place write would raise
    transform_matrix(t, q)
    quaternion_rotation(q)
    invert_transform(m)
    apply_transform(m, pts)
    project_pinhole(pts, k)
    align_camera(pts, m, k, W, H)
    compose_cam_from_lidar(m, m, m, m)
    for x, y in zip(inputs, before):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("where, delta, rigid", [
    ((0, 1), 5e-7, True),     # off-diagonal of R R^T: |error| <= 1e-6
    ((0, 1), 3e-6, False),
    ((1, 1), 5e-6, True),     # diagonal: <= 1e-6 + 1e-5 (np.allclose's atol + rtol * 1)
    ((1, 1), 2e-5, False),
    ((3, 0), 5e-9, True),     # last row [0, 0, 0, 1]: zeros within 1e-8, the 1 within 1e-8 + 1e-5
    ((3, 0), 2e-8, False),
    ((3, 3), 1e-5, True),
    ((3, 3), 2e-5, False),
])
def test_rigidity_tolerance_is_np_allclose(where, delta, rigid):
    m = np.eye(4)
    if where[0] < 3:
        # Perturb the rotation so that R R^T deviates from I by about delta at ``where``.
        m[where[0], where[1]] += delta if where[0] != where[1] else delta / 2
    else:
        m[where] += delta
    rot = m[:3, :3]
    expected = np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) and np.allclose(m[3], [0, 0, 0, 1])
    assert expected == rigid
    if rigid:
        invert_transform(m)
    else:
        with pytest.raises(ValueError, match="not rigid"):
            invert_transform(m)
