"""Inference, panoptic post-processing and PQ evaluation of a model over a shard folder (docs/design.md, Post-processing and Evaluation)."""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Subset
from tqdm import tqdm

from lcps_model.data.collate import Batch, collate_frames, network_input
from lcps_model.metrics import PanopticEvaluator, PanopticResult
from lcps_model.infer.postprocess import frame_panoptic


@dataclass(frozen=True)
class PostprocessConfig:
    """Panoptic grouping (docs/design.md, Post-processing).

    Attributes:
        threshold: centre heatmap threshold (exclusive).
        kernel: NMS window in cells (circular in phi).
        top_k: at most this many centres per frame.
        fog_threshold: with a FOG head, BEV cells whose foreground softmax probability exceeds this
            are foreground (0.5: the official argmax).
    """

    threshold: float = 0.1
    kernel: int = 5
    top_k: int = 100
    fog_threshold: float = 0.5


@torch.no_grad()
def predict_batch(net: nn.Module, batch: Batch, thing_classes: tuple[int, ...], ignore_index: int,
                  post: PostprocessConfig = PostprocessConfig()) -> list[tuple[Tensor, Tensor]]:
    """Panoptic prediction of every frame of a batch.

    Args:
        net: LCPSNet in eval mode, on the batch's device.
        batch: the frames, on the net's device (with images when the net has an image branch).
        thing_classes: thing class ids.
        ignore_index: never predicted; every point gets the best other class (docs/design.md, Benchmark outputs).
        post: grouping parameters.

    Returns:
        Per frame, in batch order: (semantic (N_b,) int64, instance (N_b,) int64) on the CPU;
        instance ids are 1..K per frame, 0 for stuff.
    """
    out = net(network_input(batch, net.cfg.uses_images))
    logits = out.point_logits.clone()
    logits[:, ignore_index] = float("-inf")
    sem = logits.argmax(dim=1)
    results = []
    offsets = batch.offsets.tolist()
    for b in range(batch.batch_size):
        rows = slice(offsets[b], offsets[b + 1])
        psem, pinst = frame_panoptic(out, b, rows, sem, thing_classes, ignore_index, post,
                                     official=net.cfg.compat == "official")
        results.append((psem.cpu(), pinst.cpu()))
    return results


def iterate_predictions(net: nn.Module, dataset: Dataset, device: torch.device, thing_classes: tuple[int, ...],
                        ignore_index: int, post: PostprocessConfig = PostprocessConfig(), batch_size: int = 2,
                        workers: int = 0, max_frames: int | None = None, progress: bool = True) -> Iterator:
    """Yield ``(batch, b, pred_sem, pred_inst)`` for every frame of ``dataset`` (b: row in ``batch``).

    The net is put in eval mode for the pass and its previous mode restored afterwards.
    """
    if max_frames is not None:
        dataset = Subset(dataset, range(min(max_frames, len(dataset))))
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers,
                        collate_fn=collate_frames)
    was_training = net.training
    net.eval()
    try:
        for batch in tqdm(loader, desc="eval", unit="batch", disable=not progress, leave=False):
            batch = batch.to(device)
            for b, (psem, pinst) in enumerate(predict_batch(net, batch, thing_classes, ignore_index, post)):
                yield batch, b, psem, pinst
    finally:
        net.train(was_training)


def evaluate_dataset(net: nn.Module, dataset, device: torch.device, post: PostprocessConfig = PostprocessConfig(),
                     batch_size: int = 2, workers: int = 0, max_frames: int | None = None,
                     progress: bool = True) -> PanopticResult:
    """PQ / mIoU of ``net`` over a labelled ShardDataset (no augmentation), the benchmark's protocol
    (nuScenes devkit; SemanticKITTI: the official evaluate_panoptic.py, segments keyed by the whole label).

    Args:
        net: LCPSNet (unwrapped), on ``device``.
        dataset: lcps_model.data.ShardDataset with labels; its manifest gives classes and min_points.
            A fused net needs it opened with ``load_images=True``.
        device: where to run.
        post: grouping parameters.
        batch_size, workers: loader settings (results do not depend on them).
        max_frames: evaluate the first N frames only.
        progress: show a tqdm bar.

    Returns:
        The evaluator's PanopticResult.

    Raises:
        ValueError: the shards have no labels.
    """
    classes = dataset.manifest.classes
    evaluator = PanopticEvaluator.from_class_info(classes)
    # SemanticKITTI: score as the official evaluate_panoptic.py scores the written .label files,
    # segments keyed by the whole uint32 label on both sides (lcps_model.infer.export.semantickitti).
    inverse = None
    if classes.get("label_source") == "semantickitti" and classes.get("inverse_map"):
        from schemas.vocabulary import ClassVocabulary

        inverse = ClassVocabulary.from_manifest_block(classes).inverse_table().astype(np.int64)
    things = tuple(int(t) for t in classes["things"])
    ignore = int(classes["ignore_index"])
    for batch, b, psem, pinst in iterate_predictions(net, dataset, device, things, ignore, post, batch_size,
                                                     workers, max_frames, progress):
        if batch.sem_labels is None:
            raise ValueError(f"{dataset.folder}: frame {batch.tokens[b]} has no labels; evaluation needs labelled shards.")
        rows = slice(int(batch.offsets[b]), int(batch.offsets[b + 1]))
        pred_sem, pred_inst = psem.numpy(), pinst.numpy()
        gt_inst = batch.inst_labels[rows].cpu().numpy()
        if inverse is not None and batch.eval_inst_labels is not None:
            pred_inst = inverse[pred_sem] | (pred_inst.astype(np.int64) << 16)
            gt_inst = batch.eval_inst_labels[rows].cpu().numpy()
        evaluator.update(pred_sem, pred_inst, batch.sem_labels[rows].cpu().numpy(), gt_inst)
    return evaluator.compute()


def read_panoptic_submission(path: Path, num_points: int, num_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """Read one nuScenes panoptic prediction file (docs/design.md, Benchmark outputs).

    Args:
        path: ``<lidar_token>_panoptic.npz`` with key ``data``: (N,) uint16 ``class * 1000 + instance``.
        num_points: N of the frame's point cloud.
        num_classes: challenge classes including ignore (17); classes must lie in 0..num_classes-1.

    Returns:
        (semantic (N,) int64, instance (N,) int64).

    Raises:
        FileNotFoundError: missing file.
        ValueError: unreadable file, wrong key, dtype, length or class range (the message says which).
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: prediction file missing; every frame of the eval set needs one "
                                f"(<lidar_token>_panoptic.npz with key 'data').")
    try:
        with np.load(path) as npz:
            keys = list(npz.files)
            data = npz["data"] if "data" in keys else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, AttributeError, zlib.error) as exc:
        raise ValueError(f"{path}: not a readable .npz archive ({exc}).") from None
    if data is None:
        raise ValueError(f"{path}: expected key 'data', found {keys}; save with np.savez_compressed(path, data=...).")
    if data.dtype != np.uint16:
        raise ValueError(f"{path}: 'data' has dtype {data.dtype}, expected uint16 (class * 1000 + instance).")
    if data.shape != (num_points,):
        raise ValueError(f"{path}: 'data' has shape {data.shape}, expected ({num_points},), one value per point "
                         f"of the LiDAR scan.")
    sem = data.astype(np.int64) // 1000
    if sem.size and sem.max() >= num_classes:
        bad = np.unique(sem[sem >= num_classes])[:5].tolist()
        raise ValueError(f"{path}: classes {bad} outside 0..{num_classes - 1} (challenge classes); map general "
                         f"classes to challenge classes before writing.")
    return sem, data.astype(np.int64) % 1000
