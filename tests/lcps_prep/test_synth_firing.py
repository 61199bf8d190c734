"""Firing azimuths of the generated LiDAR: near their lattice steps, seeded, and no longer on the
edges of the official azimuth grid (360 cells over [-3.1415926, 3.1415926])."""

from __future__ import annotations

import numpy as np

from lcps_prep.synth import rig
from lcps_prep.synth.firing import FIRING_JITTER_STEPS, RING_STAGGER_STEPS, firing_azimuths
from lcps_prep.synth.kitti_rig import HDL64_ELEVATIONS_DEG
from lcps_prep.synth.lidar import beam_directions, lidar_sweep
from lcps_prep.synth.path import EgoPath, pose_matrix
from lcps_prep.synth.world import build_world

PHI_BOUND, PHI_CELLS = 3.1415926, 360


def _on_phi_edges(xyz: np.ndarray, tol_cells: float = 1e-4) -> float:
    """Share of (N, 3) float32 points whose float32 azimuth lies within tol_cells of an official phi edge."""
    phi = np.arctan2(xyz[:, 1], xyz[:, 0]).astype(np.float64)
    cells = (phi + PHI_BOUND) / (2 * PHI_BOUND / PHI_CELLS)
    return float(np.mean(np.abs(cells - np.round(cells)) < tol_cells))


def test_firing_azimuths_stay_near_their_steps_with_a_ring_stagger():
    a, r = 1080, 32
    az = firing_azimuths(a, r, np.random.default_rng(0))
    step = 2 * np.pi / a
    assert az.shape == (a, r) and az.dtype == np.float64
    offset = az / step - np.arange(a)[:, None]
    assert offset.min() >= -3 * FIRING_JITTER_STEPS and offset.max() < 1 + RING_STAGGER_STEPS + 3 * FIRING_JITTER_STEPS
    assert np.all(np.diff(az, axis=0) > 0)  # each ring turns one way
    np.testing.assert_allclose(az - az[:, :1], np.broadcast_to(RING_STAGGER_STEPS * np.arange(r) / r * step, (a, r)),
                               atol=1e-12)
    assert np.std(np.diff(offset[:, 0])) > FIRING_JITTER_STEPS  # the firings are not evenly spaced


def test_firing_azimuths_come_from_the_given_generator():
    np.testing.assert_array_equal(firing_azimuths(720, 32, np.random.default_rng(5)),
                                  firing_azimuths(720, 32, np.random.default_rng(5)))
    rng = np.random.default_rng(5)
    assert not np.array_equal(firing_azimuths(720, 32, rng), firing_azimuths(720, 32, rng))


def test_generated_sweeps_do_not_sit_on_official_phi_edges():
    # The exact 1/3-degree lattice puts every third ray on a 1-degree edge; real firings do not.
    lattice, _ = beam_directions(1080)
    assert _on_phi_edges((10.0 * lattice).astype(np.float32)) > 0.3
    path = EgoPath((300.0, 400.0), 0.6, 9.0, 0.04)
    world = build_world(path, 1.0, 6, 6, np.random.default_rng(12))
    pos, heading = path.ego_pose(0.2)
    for elevations, steps in ((rig.LIDAR_ELEVATIONS_DEG, 1080), (HDL64_ELEVATIONS_DEG, 2048)):
        pose = pose_matrix(pos, heading) @ rig.ego_from_sensor("LIDAR_TOP")
        sweep = lidar_sweep(world, 0.2, pose, steps, 100.0, 1.5, np.random.default_rng(3), elevations)
        assert sweep.points.shape[0] > 0.5 * steps * len(elevations)
        assert _on_phi_edges(sweep.points[:, :3]) < 1e-3
