"""The culled renderers against brute force: screen rectangles, the z-buffer, LiDAR beam windows."""

from __future__ import annotations

import numpy as np
import pytest

from lcps_prep.synth import rig
from lcps_prep.synth.camera import render_camera
from lcps_prep.synth.firing import firing_azimuths
from lcps_prep.synth.kitti_rig import HDL64_ELEVATIONS_DEG
from lcps_prep.synth.lidar import beam_candidates, beam_directions
from lcps_prep.synth.path import EgoPath, pose_matrix
from lcps_prep.synth.raster import first_hits, pixel_slopes
from lcps_prep.synth.raycast import cast
from lcps_prep.synth.screen import box_corners, screen_rects
from lcps_prep.synth.world import BOX, World, build_world

# Camera looking along global +x from the origin: cam x = -global y, cam y = -global z, cam z = global x.
CAM_FROM_GLOBAL = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])


def _one_box(centre, half) -> World:
    path = EgoPath((0.0, 0.0), 0.0, 9.0, 0.0)
    one = lambda v, dt: np.array([v], dtype=dt)  # noqa: E731
    return World(path=path, kind=one(BOX, np.int8), cls=one(28, np.uint8), instance=one(0, np.int32),
                 half=np.array([half], dtype=np.float64), centre0=np.array([centre], dtype=np.float64),
                 yaw0=one(0.0, np.float64), moving=one(False, bool), s0=one(0.0, np.float64),
                 d0=one(0.0, np.float64), speed=one(0.0, np.float64), tint=one(1.0, np.float64))


def test_box_straddling_the_near_plane_gets_a_clipped_rectangle():
    # Box x in [-2, 2] (half of it behind the camera), y in [0.5, 2.5] (left), z in [-1, 1].
    world = _one_box((0.0, 1.5, 0.0), (2.0, 1.0, 1.0))
    rects = screen_rects(world, world.centre0, world.yaw0, CAM_FROM_GLOBAL, K, 100, 60)
    # Its front part has cam x in [-2.5, -0.5] and depth in (0, 2]: u <= 100 * -0.5 / 2 + 50 = 25,
    # unbounded to the left and in v, so the rectangle is u in [0, 25 + 1], every row.
    assert rects.rect[0].tolist() == [0, 59, 0, 26]
    assert rects.zmin[0] == pytest.approx(1e-6)
    # Wholly behind the camera: nothing.
    behind = _one_box((-5.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    r = screen_rects(behind, behind.centre0, behind.yaw0, CAM_FROM_GLOBAL, K, 100, 60)
    assert r.visible().size == 0 and np.isinf(r.zmin[0])
    # Wholly in front: the near face (depth 9) spans +-100 / 9 = +-11.1 px around the centre pixel;
    # floor / ceil and one pixel of margin give +-13.
    front = _one_box((10.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    r = screen_rects(front, front.centre0, front.yaw0, CAM_FROM_GLOBAL, K, 100, 60)
    assert r.rect[0].tolist() == [30 - 13, 30 + 13, 50 - 13, 50 + 13] and r.zmin[0] == pytest.approx(9.0)


def _street() -> tuple[World, EgoPath]:
    path = EgoPath((300.0, 400.0), 0.6, 9.0, 0.04)
    return build_world(path, 1.0, 6, 6, np.random.default_rng(12)), path  # a draw with a primitive across the near plane


@pytest.mark.parametrize("t", [0.0, 0.7])
def test_zbuffer_equals_unculled_ray_cast(t):
    world, path = _street()
    centre, yaw = world.state(t)
    pos, heading = path.ego_pose(t)
    straddling = 0
    for ch in rig.CAMERA_CHANNELS:
        pose = pose_matrix(pos, heading) @ rig.ego_from_sensor(ch)
        k = rig.scaled_intrinsic(ch, 96, 54)
        hits = first_hits(world, centre, yaw, pose, k, 96, 54)
        xs, ys = pixel_slopes(k, 96, 54)
        dirs = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None], 1.0), axis=-1).reshape(-1, 3) @ pose[:3, :3].T
        everything = np.arange(dirs.shape[0])
        brute = cast(pose[:3, 3], dirs, world, centre, yaw, lambda k_: everything)
        np.testing.assert_array_equal(hits.prim.ravel(), brute.prim)
        np.testing.assert_allclose(hits.depth.ravel(), brute.t, rtol=1e-9)
        z = (box_corners(world, centre, yaw) @ np.linalg.inv(pose)[:3, :3].T + np.linalg.inv(pose)[:3, 3])[..., 2]
        straddling += int(np.sum((z.min(axis=1) < 0) & (z.max(axis=1) > 0) & (np.bincount(
            hits.prim[hits.prim >= 0], minlength=world.size) > 0)))
    assert straddling > 0  # the near-plane clipping was exercised by visible primitives


def test_render_outputs_are_consistent():
    world, path = _street()
    pos, heading = path.ego_pose(0.3)
    pose = pose_matrix(pos, heading) @ rig.ego_from_sensor("CAM_FRONT")
    r = render_camera(world, 0.3, pose, rig.scaled_intrinsic("CAM_FRONT", 160, 90), 160, 90)
    assert r.colour.shape == (90, 160, 3) and r.colour.dtype == np.uint8
    sky, ground = r.object_id == -1, r.object_id == 0
    assert sky.any() and ground.any() and (r.object_id > 0).any()
    assert np.all(r.depth[sky] == 0) and np.all(r.depth[~sky] > 0) and np.all(r.general[sky] == 255)
    assert set(np.unique(r.general[ground]).tolist()) <= {24, 26, 27}
    np.testing.assert_array_equal(r.general[r.object_id > 0], world.cls[r.object_id[r.object_id > 0] - 1])


@pytest.mark.parametrize("jitter", [False, True], ids=["lattice", "firing-azimuths"])
@pytest.mark.parametrize("elevations", [rig.LIDAR_ELEVATIONS_DEG, HDL64_ELEVATIONS_DEG])
def test_beam_windows_equal_unculled_ray_cast(elevations, jitter):
    world, path = _street()
    centre, yaw = world.state(0.4)
    pos, heading = path.ego_pose(0.4)
    pose = pose_matrix(pos, heading) @ rig.ego_from_sensor("LIDAR_TOP")
    azimuths = firing_azimuths(240, len(elevations), np.random.default_rng(4)) if jitter else None
    dirs_l, _ = beam_directions(240, elevations, azimuths)
    dirs = dirs_l @ pose[:3, :3].T
    everything = np.arange(dirs.shape[0])
    select = beam_candidates(pose, world, centre, 240, elevations, 1e9, azimuths)
    culled = cast(pose[:3, 3], dirs, world, centre, yaw, select)
    brute = cast(pose[:3, 3], dirs, world, centre, yaw, lambda k: everything)
    np.testing.assert_array_equal(culled.prim, brute.prim)
    np.testing.assert_array_equal(culled.t, brute.t)


def test_beam_windows_follow_azimuths_off_the_lattice():
    # One ring at elevation 0, 360 steps of 1 degree, every firing 2.2 steps late: step 5 fires at
    # 7.2 degrees, where a 4 cm cube 20 m away (window +-0.1 degree) sits. A window on the lattice
    # (steps 6..9) would miss it.
    az = np.radians(7.2)
    world = _one_box((20.0 * np.cos(az), 20.0 * np.sin(az), 0.0), (0.02, 0.02, 0.02))
    centre, yaw = world.state(0.0)
    elevations = np.array([0.0])
    azimuths = ((np.arange(360) + 2.2) * (2 * np.pi / 360))[:, None]
    dirs, _ = beam_directions(360, elevations, azimuths)
    pose = np.eye(4)
    culled = cast(pose[:3, 3], dirs, world, centre, yaw, beam_candidates(pose, world, centre, 360, elevations, 1e9,
                                                                         azimuths))
    brute = cast(pose[:3, 3], dirs, world, centre, yaw, lambda k: np.arange(360))
    assert np.flatnonzero(brute.prim == 0).tolist() == [5]
    np.testing.assert_array_equal(culled.prim, brute.prim)
    np.testing.assert_array_equal(culled.t, brute.t)
