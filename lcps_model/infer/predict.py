"""Run a trained model over every frame of a shard folder: per-frame semantic and panoptic predictions.

Evaluation mode, no augmentation; each frame's result depends only on that frame (docs/design.md, Official-code defects not copied, 3), so
batch size and order do not change it. Export (``lcps_model.infer.export``) and pictures
(``lcps_model.infer.render``) consume the ``FramePrediction`` records this module yields.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from lcps_model.nn.inputs import PointBatch
from lcps_model.data import ShardDataset, collate_frames
from lcps_model.data.collate import Batch
from lcps_model.data.collate import network_input as collate_network_input
from lcps_model.infer.evaluate import PostprocessConfig
from lcps_model.infer.postprocess import frame_panoptic


@dataclass(frozen=True)
class FramePrediction:
    """The model's answer for one frame (numpy, CPU; N = points of the source scan).

    Attributes:
        index: position of the frame in the shard folder.
        token: LiDAR token (nuScenes sample_data token; KITTI 'SS_NNNNNN').
        semantic: (N,) int64 best non-ignore class of each point (the lidarseg answer).
        panoptic_class: (N,) int64 class after panoptic grouping: thing points without an instance
            are the ignore class (void), instance points take their instance's majority class.
        instance: (N,) int64 instance id, 1..K in the frame, 0 for stuff and void points.
    """

    index: int
    token: str
    semantic: np.ndarray
    panoptic_class: np.ndarray
    instance: np.ndarray

    @property
    def num_points(self) -> int:
        return int(self.semantic.shape[0])


@dataclass(frozen=True)
class LoadedModel:
    """A checkpoint rebuilt for inference.

    Attributes:
        net: the network in eval mode on its device.
        classes: the class block it was trained with (manifest ``classes``).
        post: the post-processing settings of its training config.
        uses_camera: whether the network reads camera images (recorded in submissions).
        checkpoint: the path it was loaded from.
    """

    net: nn.Module
    classes: dict[str, Any]
    post: PostprocessConfig
    uses_camera: bool
    checkpoint: Path

    @property
    def things(self) -> tuple[int, ...]:
        return tuple(int(t) for t in self.classes["things"])

    @property
    def ignore_index(self) -> int:
        return int(self.classes["ignore_index"])


def model_uses_camera(net: nn.Module) -> bool:
    """Whether the network reads camera images (``ModelConfig.uses_images``: a fusion mode other than "none")."""
    return bool(getattr(getattr(net, "cfg", None), "uses_images", False))


def load_for_inference(checkpoint: str | os.PathLike, device: torch.device) -> LoadedModel:
    """Rebuild a checkpoint written by ``lcps-train`` (``lcps_model.train.checkpoint`` format).

    Raises:
        FileNotFoundError: no such file. ValueError: not an LCPS checkpoint.
    """
    from lcps_model.train.checkpoint import load_model
    from lcps_model.train.config import TrainConfig

    net, state = load_model(checkpoint, device)
    post = TrainConfig.from_dict(state["train_config"]).postprocess if "train_config" in state else PostprocessConfig()
    return LoadedModel(net=net.eval(), classes=state["classes"], post=post, uses_camera=model_uses_camera(net),
                       checkpoint=Path(checkpoint))


def semantic_from_logits(logits: Tensor, ignore_index: int) -> Tensor:
    """Best class of every point, never the ignore class (docs/design.md, Benchmark outputs; Official-code defects not copied, 9: no random fill).

    Args:
        logits: (N, M) float point logits.
        ignore_index: the class that is never chosen.

    Returns:
        (N,) int64 argmax over the classes other than ``ignore_index`` (ties: the lower class id).
    """
    masked = logits.clone()
    masked[:, ignore_index] = float("-inf")
    return masked.argmax(dim=1)


def network_input(model: LoadedModel, batch: Batch) -> PointBatch:
    """What the network's ``forward`` takes: the point batch, plus images and pairs for a fused model
    (``lcps_model.data.collate.network_input``, shared with training and evaluation).

    Raises:
        ValueError: a fused model but the batch was loaded without images.
    """
    return collate_network_input(batch, model.uses_camera)


@torch.no_grad()
def predict_batch(model: LoadedModel, batch: Batch) -> list[tuple[Tensor, Tensor, Tensor]]:
    """Per frame of ``batch`` (on the model's device): (semantic, panoptic_class, instance), (N_b,) int64 CPU."""
    out = model.net(network_input(model, batch))
    sem = semantic_from_logits(out.point_logits, model.ignore_index)
    post = model.post
    offsets = batch.offsets.tolist()
    results = []
    for b in range(batch.batch_size):
        rows = slice(offsets[b], offsets[b + 1])
        psem, pinst = frame_panoptic(out, b, rows, sem, model.things, model.ignore_index, post,
                                     official=model.net.cfg.compat == "official")
        results.append((sem[rows].cpu(), psem.cpu(), pinst.cpu()))
    return results


def open_dataset(model: LoadedModel, folder: str | os.PathLike) -> ShardDataset:
    """The shard folder as an evaluation dataset (no augmentation, images only when the model uses them).

    Raises:
        ValueError: the folder's classes differ from the checkpoint's.
    """
    dataset = ShardDataset(folder, load_images=model.uses_camera, augment=None)
    if dataset.manifest.classes["names"] != model.classes["names"]:
        raise ValueError(f"{folder}: class names {dataset.manifest.classes['names'][:4]}... differ from those "
                         f"{model.checkpoint} was trained on ({len(model.classes['names'])} classes); predict on shards "
                         f"of the dataset the model was trained for.")
    return dataset


def iterate_predictions(model: LoadedModel, dataset: ShardDataset, device: torch.device, batch_size: int = 1,
                        workers: int = 0, frames: list[int] | None = None,
                        progress: bool = True) -> Iterator[FramePrediction]:
    """Yield one ``FramePrediction`` per frame, in shard order.

    Args:
        model: from ``load_for_inference``.
        dataset: from ``open_dataset``.
        device: where the model runs.
        batch_size, workers: loader settings (results do not depend on them).
        frames: positions to predict (default: every frame).
        progress: tqdm bar over frames on stderr.

    Raises:
        ValueError: a frame's point count differs from the frames table (prediction counts always
            equal the source scan's).
    """
    indices = list(range(len(dataset))) if frames is None else list(frames)
    loader = DataLoader(Subset(dataset, indices), batch_size=batch_size, shuffle=False, num_workers=workers,
                        collate_fn=collate_frames)
    position = iter(indices)
    with tqdm(total=len(indices), desc="predict", unit="frame", disable=not progress) as bar:
        for batch in loader:
            batch = batch.to(device)
            for token, (sem, psem, pinst) in zip(batch.tokens, predict_batch(model, batch)):
                index = next(position)
                expected = dataset.num_points[index]
                if sem.shape[0] != expected:
                    raise ValueError(f"{dataset.folder}: frame {token} gave {sem.shape[0]} predictions for "
                                     f"{expected} points.")
                yield FramePrediction(index=index, token=token, semantic=sem.numpy(), panoptic_class=psem.numpy(),
                                      instance=pinst.numpy())
                bar.update(1)


__all__ = ["FramePrediction", "LoadedModel", "iterate_predictions", "load_for_inference", "model_uses_camera",
           "network_input", "open_dataset", "predict_batch", "semantic_from_logits"]
