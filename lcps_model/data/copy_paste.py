"""Instance copy-paste ("contmix", the official SemanticKITTI augmentation; docs/design.md, Training).

Thing instances of other frames (the shard folder's instance database, ``schemas.instance_db``) are
pasted onto ground patches of the frame, before the rigid augmentation (the official order). Per
frame, with the official rules:

1. ground patches: per ground class, the frame's points of that class binned on a 5 m xy grid
   (``round(xy / 5)``); a cell with >= 20 points is a patch, at the centroid of its points;
2. a count drawn uniformly from ``count_range`` (2..10), that many thing classes drawn uniformly with
   replacement, and per class that many database instances, uniformly with replacement;
3. per class in ascending id, per instance: up to 5 patches of each ground class the thing may stand
   on (``class_ground``; drawn with replacement), in a random order; on each patch up to 5 tries.
   A try moves the patch centre by uniform +-1 m in x, y and up by uniform 0..0.05 m, turns the
   instance about its centre by one of four choices (``flip``), rotates it by uniform +-pi/20 about
   its centre, and places it so that its lowest point sits at the patch centre (xy: its mean). The
   try is refused when the frame points strictly inside the placed instance's axis-aligned box hold
   more than ``thing_overlap`` (0.1 %) of the instance's point count in thing points, or more than
   ``stuff_overlap`` (5 %) in other points; already pasted instances count as frame points. The
   moves of a try build on those of the tries before it (as in the official loop);
4. after each instance of a class, the class's remaining instances are dropped once more than
   ``max_points`` (5000) points were pasted in the frame (the official cap, checked per class).

The four turns (official ``instance_flip``, with ``a`` the unit vector from the sensor to the
instance centre, angle theta): by pi, by pi - 2 theta, by -2 theta, or none. In the official code
the "none" case also moves the instance by minus its centre (so it is not placed on the patch); that
defect is kept only with ``none_turn_shift`` (the ``-official`` presets).

The official code draws the count once per run (``random.randint(2, 10)`` in its constructor), which
makes the number of pasted instances a property of the run, not of the frame; here it is drawn per
frame from the same range. A frame without a patch for a drawn class, or a class without an
instance in the database, pastes nothing for it (the official code stops with an error there).

Pasted points get no point-camera pair (no image feature), and a new instance label unique in the
frame; every per-point field of the sample is extended (:func:`extend_points`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np
import torch

from lcps_model.data.sample import FrameSample

KITTI_CLASS_GROUND: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("car", ("road", "parking")),
    ("bicycle", ("road", "sidewalk")),
    ("motorcycle", ("road",)),
    ("truck", ("road",)),
    ("other-vehicle", ("road",)),
    ("person", ("road", "parking", "sidewalk")),
    ("bicyclist", ("road", "sidewalk")),
    ("motorcyclist", ("road",)),
)
"""The official SemanticKITTI pairs: thing class -> ground classes it may be pasted on."""

NON_POINT_FIELDS = frozenset({"token", "pair_point", "pair_camera", "pair_uv", "camera_size", "camera_valid", "images"})
"""``FrameSample`` fields that are not one row per point; every other field is extended by the paste."""


@dataclass(frozen=True)
class CopyPasteConfig:
    """Instance copy-paste of a training frame (module docstring: the official rules).

    Attributes:
        enabled: paste (needs the shard folder's instance database); off by default, on in the
            SemanticKITTI presets.
        count_range: (lo, hi): instances drawn per frame, uniform in lo..hi inclusive.
        class_ground: (thing class name, ground class names) pairs; thing classes not listed are never pasted.
        ground_cell: xy cell of the ground patches, metres.
        ground_min_points: points a cell needs to be a patch.
        patches_per_ground: patches drawn per ground class and instance.
        tries_per_patch: placements tried on one patch.
        shift_xy: patch-centre move per try, uniform +-shift_xy metres in x and y.
        lift_z: patch-centre lift per try, uniform 0..lift_z metres.
        flip: the four-way turn per try.
        rotate_max: rotation per try, uniform +-rotate_max radians (0: none).
        thing_overlap: most thing points inside the placed box, as a fraction of the instance's points.
        stuff_overlap: most other points inside the placed box, same fraction.
        max_points: pasted points after which a class's remaining instances are dropped.
        none_turn_shift: keep the official defect of the "no turn" case (the instance moved by minus
            its centre); the ``-official`` presets only.
    """

    enabled: bool = False
    count_range: tuple[int, int] = (2, 10)
    class_ground: tuple[tuple[str, tuple[str, ...]], ...] = KITTI_CLASS_GROUND
    ground_cell: float = 5.0
    ground_min_points: int = 20
    patches_per_ground: int = 5
    tries_per_patch: int = 5
    shift_xy: float = 1.0
    lift_z: float = 0.05
    flip: bool = True
    rotate_max: float = math.pi / 20
    thing_overlap: float = 0.001
    stuff_overlap: float = 0.05
    max_points: int = 5000
    none_turn_shift: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.count_range
        if not 0 <= lo <= hi:
            raise ValueError(f"CopyPasteConfig.count_range={self.count_range}; expected 0 <= lo <= hi.")
        if not self.ground_cell > 0:
            raise ValueError(f"CopyPasteConfig.ground_cell={self.ground_cell} must be > 0 metres.")
        for name in ("ground_min_points", "patches_per_ground", "tries_per_patch", "max_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"CopyPasteConfig.{name}={getattr(self, name)} must be >= 1.")
        for name in ("shift_xy", "lift_z", "rotate_max", "thing_overlap", "stuff_overlap"):
            if getattr(self, name) < 0:
                raise ValueError(f"CopyPasteConfig.{name}={getattr(self, name)} must be >= 0.")


class InstanceSource(Protocol):
    """What the paste needs from an instance database (``schemas.instance_db.InstanceDatabase``)."""

    raw_label: np.ndarray  # (M,) int64 whole SemanticKITTI label of each instance

    def points(self, row: int) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class PasteClasses:
    """The class facts the paste needs, resolved once per dataset.

    Attributes:
        things: (T,) thing train ids that may be pasted, in ascending order.
        ground: per thing, the ground train ids it may stand on.
        pools: per thing, the database rows of that class.
        thing_ids: every thing train id of the shards (the overlap test's "thing points").
    """

    things: tuple[int, ...]
    ground: tuple[tuple[int, ...], ...]
    pools: tuple[np.ndarray, ...]
    thing_ids: tuple[int, ...]

    @classmethod
    def build(cls, cfg: CopyPasteConfig, names: Sequence[str], things: Sequence[int], db_classes: np.ndarray,
              where: str) -> "PasteClasses":
        """Resolve ``cfg.class_ground`` against the manifest's class names.

        Args:
            names: train class names (the manifest's ``classes.names``).
            things: thing train ids.
            db_classes: (M,) int64 train id of each database instance.
            where: names the shard folder in errors.

        Raises:
            ValueError: a class name of ``class_ground`` that is not a class of the folder, or a
                listed thing that is not a thing class.
        """
        index = {n: i for i, n in enumerate(names)}
        unknown = sorted({n for t, g in cfg.class_ground for n in (t, *g)} - index.keys())
        if unknown:
            raise ValueError(f"{where}: augment.copy_paste.class_ground names {unknown}, which are not classes of these "
                             f"shards ({list(names)}); copy-paste is for SemanticKITTI shards.")
        pairs = sorted((index[t], tuple(index[n] for n in g)) for t, g in cfg.class_ground)
        if not pairs:
            raise ValueError(f"{where}: augment.copy_paste.class_ground is empty; list the thing classes to paste or "
                             f"turn copy-paste off (augment.copy_paste.enabled=false).")
        not_things = [names[t] for t, _ in pairs if t not in set(things)]
        if not_things:
            raise ValueError(f"{where}: augment.copy_paste.class_ground pastes {not_things}, which are not thing classes.")
        return cls(things=tuple(t for t, _ in pairs), ground=tuple(g for _, g in pairs),
                   pools=tuple(np.flatnonzero(db_classes == t) for t, _ in pairs), thing_ids=tuple(int(t) for t in things))


@dataclass(frozen=True)
class Pasted:
    """The instances a paste added, in paste order.

    Attributes:
        xyz: (M, 3) float64 placed points, LiDAR frame of the target frame, metres.
        intensity: (M,) float32 remission of the source points.
        raw_label: (M,) int64 new whole SemanticKITTI label per point: the source instance's
            semantic id with an instance number unused in the frame.
        rows: database row of each pasted instance.
    """

    xyz: np.ndarray
    intensity: np.ndarray
    raw_label: np.ndarray
    rows: tuple[int, ...]


def ground_patches(xyz: np.ndarray, sem: np.ndarray, ground: int, cfg: CopyPasteConfig) -> np.ndarray:
    """Patch centres of one ground class.

    Args:
        xyz: (N, 3) float64 frame points, metres.
        sem: (N,) int64 train ids.
        ground: the ground train id.

    Returns:
        (G, 3) float64 centroids of the cells (``round(xy / ground_cell)``, half to even) holding at
        least ``ground_min_points`` points of the class, in ascending cell order.
    """
    pts = xyz[sem == ground]
    if not len(pts):
        return np.zeros((0, 3))
    cells = np.round(pts[:, :2] / cfg.ground_cell).astype(np.int64)
    cells -= cells.min(axis=0)
    # One int64 key per cell, ascending in (x cell, y cell) like a row-wise unique, but a 1-D sort.
    key = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, pts)
    return (sums / counts[:, None])[counts >= cfg.ground_min_points]


def turn(xy: np.ndarray, centre: np.ndarray, choice: int, shift_on_none: bool) -> np.ndarray:
    """The official four-way instance "flip" (each a rotation about the instance centre).

    Args:
        xy: (n, 2) float64 instance points.
        centre: (2,) float64 the instance centre, defining theta = atan2(y, x).
        choice: 0 by pi, 1 by pi - 2 theta, 2 by -2 theta, 3 none.
        shift_on_none: choice 3 returns ``xy - centre`` (the official defect) instead of ``xy``.

    Returns:
        (n, 2) float64.
    """
    local = xy - centre
    if choice == 0:
        return centre - local
    if choice == 3:
        return local if shift_on_none else xy
    radius = float(np.hypot(*centre))
    if radius == 0.0:
        return xy  # no azimuth, no axis to turn about (a centre on the sensor's axis)
    a, b = centre / radius
    if choice == 2:
        a, b = -b, a  # the short axis
    matrix = np.array([[b * b - a * a, -2 * a * b], [2 * a * b, b * b - a * a]])
    return local @ matrix.T + centre


def rotate_about(xyz: np.ndarray, centre: np.ndarray, angle: float) -> np.ndarray:
    """Rotate (n, 3) points about the vertical axis through ``centre`` by ``-angle`` (clockwise seen
    from above, the official ``rotate_origin``); radians."""
    c, s = math.cos(angle), math.sin(angle)
    local = xyz - centre
    out = local.copy()
    out[:, 0] = local[:, 0] * c + local[:, 1] * s
    out[:, 1] = -local[:, 0] * s + local[:, 1] * c
    return out + centre


def _uniform(generator: torch.Generator, n: int = 1) -> np.ndarray:
    return torch.rand(n, generator=generator, dtype=torch.float64).numpy()


def _integers(generator: torch.Generator, high: int, n: int) -> np.ndarray:
    return torch.randint(0, high, (n,), generator=generator).numpy()


def paste_instances(xyz: np.ndarray, sem: np.ndarray, raw_label: np.ndarray, source: InstanceSource,
                    classes: PasteClasses, cfg: CopyPasteConfig, generator: torch.Generator) -> Pasted:
    """Choose and place the instances of one frame (module docstring: the rules).

    Args:
        xyz: (N, 3) float64 frame points, LiDAR frame, metres.
        sem: (N,) int64 train ids (ground patches and the overlap test).
        raw_label: (N,) int64 whole SemanticKITTI labels of the frame (new instance numbers avoid theirs).
        source: the instance database.
        classes: :meth:`PasteClasses.build` for this folder.
        cfg: the rules.
        generator: the only source of randomness.

    Returns:
        The pasted points; ``xyz`` itself is not modified.
    """
    lo, hi = cfg.count_range
    count = int(_integers(generator, hi - lo + 1, 1)[0]) + lo
    drawn, per_class = np.unique(_integers(generator, len(classes.things), count), return_counts=True)
    patches = {g: ground_patches(xyz, sem, g, cfg) for g in sorted({g for gs in classes.ground for g in gs})}
    world, thing = xyz, np.isin(sem, classes.thing_ids)
    next_id = int((raw_label >> 16).max(initial=0)) + 1
    out_xyz, out_int, out_raw, rows = [], [], [], []
    pasted_points = 0
    for k, n_k in zip(drawn.tolist(), per_class.tolist()):
        pool = classes.pools[k]
        if not len(pool):
            continue
        for row in pool[_integers(generator, len(pool), n_k)].tolist():
            points, intensity = source.points(row)
            placed = _place(points.astype(np.float64), classes.ground[k], patches, world, thing, cfg, generator)
            if placed is not None:
                if next_id > 0xFFFF:
                    raise ValueError("copy-paste: no free instance number left in the frame (raw label bits 16..31).")
                label = (int(source.raw_label[row]) & 0xFFFF) | (next_id << 16)
                next_id += 1
                world = np.concatenate([world, placed])
                thing = np.concatenate([thing, np.ones(len(placed), dtype=bool)])
                out_xyz.append(placed)
                out_int.append(intensity.astype(np.float32))
                out_raw.append(np.full(len(placed), label, dtype=np.int64))
                rows.append(row)
                pasted_points += len(placed)
            if pasted_points > cfg.max_points:
                break
    if not rows:
        return Pasted(np.zeros((0, 3)), np.zeros(0, dtype=np.float32), np.zeros(0, dtype=np.int64), ())
    return Pasted(np.concatenate(out_xyz), np.concatenate(out_int), np.concatenate(out_raw), tuple(rows))


def _place(points: np.ndarray, ground: tuple[int, ...], patches: dict[int, np.ndarray], world: np.ndarray,
           thing: np.ndarray, cfg: CopyPasteConfig, generator: torch.Generator) -> np.ndarray | None:
    """Place one instance ((n, 3) float64, source frame) on a patch; its placed points, or None."""
    centre = points.mean(axis=0)
    centre[2] = points[:, 2].min()
    candidates = [patches[g][_integers(generator, len(patches[g]), cfg.patches_per_ground)] for g in ground if len(patches[g])]
    if not candidates:
        return None
    candidates = np.concatenate(candidates)
    candidates = candidates[torch.randperm(len(candidates), generator=generator).numpy()]
    n = len(points)
    for target in candidates:
        for _ in range(cfg.tries_per_patch):
            target[:2] += (2.0 * _uniform(generator, 2) - 1.0) * cfg.shift_xy
            target[2] += _uniform(generator)[0] * cfg.lift_z
            if cfg.flip:
                choice = int(_integers(generator, 4, 1)[0])
                points[:, :2] = turn(points[:, :2], centre[:2], choice, cfg.none_turn_shift)
            if cfg.rotate_max > 0:
                points = rotate_about(points, centre, float((2.0 * _uniform(generator)[0] - 1.0) * cfg.rotate_max))
            placed = points + (target - centre)
            lo, hi = placed.min(axis=0), placed.max(axis=0)
            near = np.flatnonzero((world[:, 0] > lo[0]) & (world[:, 0] < hi[0]))  # x first: most points fail there
            inside = near[np.all((world[near, 1:] > lo[1:]) & (world[near, 1:] < hi[1:]), axis=1)]
            things_inside = int(np.count_nonzero(thing[inside]))
            if things_inside / n > cfg.thing_overlap:
                continue
            if (len(inside) - things_inside) / n > cfg.stuff_overlap:
                continue
            return placed
    return None


def extend_points(sample: FrameSample, xyz: torch.Tensor, intensity: torch.Tensor,
                  labels: dict[str, torch.Tensor | None]) -> FrameSample:
    """Append M points to every per-point field of ``sample``; pairs, cameras and images unchanged.

    Args:
        sample: the frame (N points).
        xyz: (M, 3) float32, metres.
        intensity: (M,) float32.
        labels: every other per-point field of ``FrameSample`` (all but :data:`NON_POINT_FIELDS`,
            ``xyz`` and ``intensity``) -> its (M, ...) values, or None where the frame's is None.

    Returns:
        A new sample of N + M points whose first N rows are ``sample``'s.

    Raises:
        ValueError: a per-point field without pasted values, or whose lengths do not add up.
    """
    pasted = {"xyz": xyz, "intensity": intensity, **labels}
    changes = {}
    m = int(xyz.shape[0])
    for f in dataclasses.fields(FrameSample):
        if f.name in NON_POINT_FIELDS:
            continue
        ours = getattr(sample, f.name)
        if f.name not in pasted:
            raise ValueError(f"copy-paste: FrameSample.{f.name} is a per-point field without values for pasted points; "
                             f"give them in ShardDataset._label_fields (lcps_model/data/dataset.py).")
        theirs = pasted[f.name]
        if ours is None or theirs is None:
            if ours is not theirs:
                raise ValueError(f"copy-paste: FrameSample.{f.name} is {'None' if ours is None else 'set'} for the frame "
                                 f"but {'None' if theirs is None else 'set'} for the pasted points.")
            continue
        if ours.shape[0] != sample.num_points or theirs.shape[0] != m:
            raise ValueError(f"copy-paste: FrameSample.{f.name} has {ours.shape[0]} frame rows (points: {sample.num_points}) "
                             f"and {theirs.shape[0]} pasted rows (pasted points: {m}).")
        changes[f.name] = torch.cat([ours, theirs.to(ours.dtype)])
    return sample.replace(**changes)


LabelFields = Callable[[np.ndarray], "dict[str, torch.Tensor | None]"]
"""Raw labels (M,) int64 -> the per-point label fields of FrameSample (ShardDataset._label_fields)."""


def copy_paste(sample: FrameSample, source: InstanceSource, classes: PasteClasses, cfg: CopyPasteConfig,
               generator: torch.Generator, label_fields: LabelFields) -> FrameSample:
    """Paste database instances into one labelled SemanticKITTI frame.

    Args:
        sample: the frame, unaugmented; needs ``sem`` and ``eval_inst`` (the whole raw labels).
        source: the instance database.
        classes: :meth:`PasteClasses.build` for this folder.
        cfg: the rules.
        generator: the only source of randomness.
        label_fields: maps the pasted points' raw labels to the label fields, as the frame's were mapped.

    Returns:
        The frame with N + M points (frame points first); pairs, cameras and images unchanged.

    Raises:
        ValueError: an unlabelled frame, or one without whole raw labels (not SemanticKITTI).
    """
    if sample.sem is None or sample.eval_inst is None:
        raise ValueError(f"copy-paste: frame {sample.token} has no SemanticKITTI labels (sem and the raw label key); "
                         f"copy-paste needs labelled SemanticKITTI frames.")
    pasted = paste_instances(sample.xyz.double().numpy(), sample.sem.numpy(), sample.eval_inst.numpy(), source, classes,
                             cfg, generator)
    return extend_points(sample, torch.from_numpy(pasted.xyz).float(), torch.from_numpy(pasted.intensity),
                         label_fields(pasted.raw_label))


__all__ = ["KITTI_CLASS_GROUND", "NON_POINT_FIELDS", "CopyPasteConfig", "InstanceSource", "LabelFields", "PasteClasses",
           "Pasted", "copy_paste", "extend_points", "ground_patches", "paste_instances", "rotate_about", "turn"]
