"""Firing azimuths of a spinning LiDAR: where each ring fires at each azimuth step of one sweep.

A real spinning LiDAR does not fire on an exact angular lattice. Its firings are not synchronised
with the azimuth at which a sweep starts; the lasers of one firing cycle fire one after another
while the head turns, so each ring is offset by its place in the cycle; and the motor speed and the
encoder jitter the azimuth of every firing slightly. Firing on the exact lattice ``j * 360 / A``
degrees instead would put a fixed share of the points exactly on the edges of any azimuth grid
whose cell size divides the lattice step (with 1,080 steps, every third point on a 1-degree edge),
a case real data does not have.
"""

from __future__ import annotations

import numpy as np

RING_STAGGER_STEPS = 0.5
"""The rings of one firing cycle fire in order within this fraction of an azimuth step: ring r of R
at ``RING_STAGGER_STEPS * r / R`` steps after the cycle's start."""

FIRING_JITTER_STEPS = 0.05
"""Standard deviation of the per-firing azimuth jitter (motor speed, encoder), in azimuth steps;
clipped at three standard deviations."""


def firing_azimuths(azimuth_steps: int, n_rings: int, rng: np.random.Generator) -> np.ndarray:
    """Azimuths of one sweep's firings.

    Firing ``j`` of ring ``r`` is at ``(j + phase + jitter_j + RING_STAGGER_STEPS * r / R) * step``
    with ``step = 2 pi / A``, a sweep phase uniform in [0, 1) and a per-firing jitter shared by the
    rings of the firing. Every azimuth lies within ``[j - 0.15, j + 1.65)`` steps of ``j * step``.

    Args:
        azimuth_steps: A, firings per turn (>= 1).
        n_rings: R, beams fired per firing (>= 1).
        rng: draws the phase (1 value) and the jitter (A values), in that order.

    Returns:
        (A, R) float64 azimuths, radians from the LiDAR's +x axis towards +y, increasing with j
        (values may pass 2 pi at the end of the turn).

    Raises:
        ValueError: on a non-positive azimuth_steps or n_rings.
    """
    if azimuth_steps < 1 or n_rings < 1:
        raise ValueError(f"firing_azimuths needs azimuth_steps >= 1 and n_rings >= 1; got {azimuth_steps}, {n_rings}")
    phase = rng.uniform(0.0, 1.0)
    limit = 3.0 * FIRING_JITTER_STEPS
    jitter = np.clip(rng.normal(0.0, FIRING_JITTER_STEPS, azimuth_steps), -limit, limit)
    stagger = RING_STAGGER_STEPS * np.arange(n_rings) / n_rings
    steps = np.arange(azimuth_steps)[:, None] + phase + jitter[:, None] + stagger[None, :]  # (A, R)
    return steps * (2 * np.pi / azimuth_steps)
