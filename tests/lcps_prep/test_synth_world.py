"""The generated world: colour twins come in mirrored couples (same distances to the ego path)."""

from __future__ import annotations

import numpy as np

from lcps_prep.synth import classes as C
from lcps_prep.synth.path import EgoPath
from lcps_prep.synth.world import build_world


def test_colour_twins_are_mirrored_couples_with_random_sides():
    truck_left = total = 0
    for seed in range(6):
        path = EgoPath((300.0, 400.0), 0.6, 9.0, 0.04)
        world = build_world(path, 5.0, 6, 0, np.random.default_rng(seed), n_twins=6)  # n_far=0: couples only
        trucks = np.flatnonzero(world.cls == C.TRUCK)
        trailers = np.flatnonzero(world.cls == C.TRAILER)
        assert trucks.size == trailers.size >= 3  # 3 mid-range couples at least, plus parked ones
        for i in trucks:
            mirror = trailers[(np.abs(world.s0[trailers] - world.s0[i]) < 1e-9)
                              & (np.abs(world.d0[trailers] + world.d0[i]) < 1e-9)]
            assert mirror.size == 1, (seed, i)
            j = mirror[0]
            assert world.speed[j] == world.speed[i] and world.moving[j] == world.moving[i]
            np.testing.assert_array_equal(world.half[j], world.half[i])
            truck_left += int(world.d0[i] > 0)
            total += 1
    assert 0.3 < truck_left / total < 0.7  # the side says nothing about the class
