"""Per-class appearance (colour, texture) and LiDAR material (intensity) of the generated world.

General class indices are those of ``schemas.classes.NUSCENES_GENERAL``. The colour twins have
identical sizes, shapes, textures and intensities and differ only in colour.
"""

from __future__ import annotations

ROAD, SIDEWALK, TERRAIN, MANMADE, VEGETATION = 24, 26, 27, 28, 30
PEDESTRIAN, BARRIER, CONE, BICYCLE, BUS, CAR, CONSTRUCTION, MOTORCYCLE, TRAILER, TRUCK = (
    2, 9, 12, 14, 16, 17, 18, 21, 22, 23)
THING_CLASSES = (PEDESTRIAN, BARRIER, CONE, BICYCLE, BUS, CAR, CONSTRUCTION, MOTORCYCLE, TRAILER, TRUCK)
COLOUR_TWINS = ((TRUCK, TRAILER),)
"""Pairs of general classes that only a camera can tell apart."""

BOX_SIZE = {
    CAR: (4.5, 1.9, 1.6), TRUCK: (8.0, 2.5, 3.2), TRAILER: (8.0, 2.5, 3.2), BUS: (11.0, 2.9, 3.4),
    CONSTRUCTION: (6.0, 2.8, 3.0), PEDESTRIAN: (0.6, 0.6, 1.75), BARRIER: (0.5, 2.0, 1.0),
    BICYCLE: (1.7, 0.5, 1.1), MOTORCYCLE: (2.1, 0.8, 1.4),
}
"""general class -> (length, width, height) metres of its box; varied +-10 % except twins."""

CYLINDER_SIZE = {CONE: (0.18, 0.75)}
"""general class -> (radius, height) metres of its vertical cylinder."""

INTENSITY = {
    ROAD: 8.0, SIDEWALK: 22.0, TERRAIN: 12.0, MANMADE: 30.0, VEGETATION: 16.0,
    PEDESTRIAN: 14.0, BARRIER: 90.0, CONE: 120.0, BICYCLE: 26.0, BUS: 48.0, CAR: 40.0,
    CONSTRUCTION: 45.0, MOTORCYCLE: 34.0, TRAILER: 55.0, TRUCK: 55.0,
}
"""general class -> mean LiDAR intensity (0..255)."""

COLOUR_BGR = {
    ROAD: (70, 70, 72), SIDEWALK: (165, 170, 175), TERRAIN: (60, 120, 110), MANMADE: (120, 140, 170),
    VEGETATION: (40, 140, 50), PEDESTRIAN: (60, 40, 200), BARRIER: (30, 200, 240), CONE: (0, 110, 255),
    BICYCLE: (200, 60, 160), BUS: (40, 200, 230), CAR: (215, 215, 210), CONSTRUCTION: (20, 170, 210),
    MOTORCYCLE: (130, 20, 90), TRAILER: (225, 70, 20), TRUCK: (20, 20, 225),
}
"""general class -> base colour, BGR 0..255. The colour twins are saturated red (truck) and blue
(trailer) of equal brightness, far from each other and from the sky, so the camera tells them apart
even in a few pixels of a 0.4-scale image."""

TEXTURE = {
    ROAD: "lanes", SIDEWALK: "tiles", TERRAIN: "noise", MANMADE: "windows", VEGETATION: "leaves",
    PEDESTRIAN: "stripes_h", BARRIER: "stripes_d", CONE: "bands", BICYCLE: "plain",
    BUS: "windows_low", CAR: "windows_low", CONSTRUCTION: "stripes_d", MOTORCYCLE: "plain",
    TRAILER: "panels", TRUCK: "panels",
}
"""general class -> texture pattern name (see camera.texture)."""

SKY_BGR = (235, 200, 150)
