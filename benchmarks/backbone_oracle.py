"""Can the network learn to use a new cue at the backbone input? A class oracle instead of the camera.

Diagnostic behind docs/fusion.md ("Why the colour was not learnt"): start from fusion_gain's cached
stage-1 LiDAR-only model (or from scratch), add ``amplitude`` x (per-channel std) x (+1 on truck
voxels, -1 on trailer voxels) to the backbone input (the output of the Linear + activation in front
of the Cylinder3D U-Net), train ``--steps`` steps with the given centre / offset loss weights, and
print the backbone gradient of each weighted loss term (before training) and how the colour twins'
points are labelled on training and held-out frames. A perfect cue that the training does not pick
up says that the optimisation, not the camera path, is the obstacle.

    .venv/bin/python benchmarks/backbone_oracle.py --work /tmp/lcps_fg_bal --steps 300 \\
        [--amplitude 1] [--center-weight 100 --offset-weight 10] [--from-scratch]

Needs a ``benchmarks/fusion_gain.py --work DIR`` run with the default stage 1 (e.g. with
``--skip-fused``) to have cached the stage-1 model in DIR/models.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fusion_gain  # noqa: E402  (the benchmark's data, model config and cache)

from lcps_model.data import AugmentConfig, ShardDataset, collate_frames  # noqa: E402
from lcps_model.data.collate import network_input  # noqa: E402
from lcps_model.losses import LossConfig  # noqa: E402
from lcps_model.network import LCPSNet  # noqa: E402
from lcps_model.targets import voxel_labels  # noqa: E402
from lcps_model.train.step import forward_loss  # noqa: E402


class OracleNet(LCPSNet):
    """LCPSNet whose backbone input gets the twin oracle of the ``point_labels`` it is called with
    (``forward_loss`` passes the batch's labels)."""

    def __init__(self, cfg, amplitude: float, twins: tuple[int, int], ignore_index: int):
        super().__init__(cfg)
        self.amplitude, self.twins, self.ignore_index = amplitude, twins, ignore_index
        self._labels = self._point_voxel = None
        self.compress.register_forward_hook(self._add_oracle)

    def forward(self, batch, point_labels=None):
        if point_labels is None:
            raise ValueError("OracleNet needs the point labels (its oracle is made of them)")
        self._labels = point_labels
        return super().forward(batch, point_labels)

    def voxelize(self, batch):
        voxels = super().voxelize(batch)
        self._point_voxel = voxels.point_voxel
        return voxels

    def _add_oracle(self, module, inputs, out):
        labels = voxel_labels(self._point_voxel, self._labels, out.shape[0], self.cfg.num_classes,
                              ignore_index=self.ignore_index)
        sign = (labels == self.twins[0]).float() - (labels == self.twins[1]).float()
        return out + self.amplitude * sign[:, None] * out.detach().std(0, keepdim=True)


def twin_confusion(net: OracleNet, folder: Path, frames: int) -> str:
    """'truck -> truck a / trailer b; trailer -> ...' point fractions over the first frames."""
    ds = ShardDataset(folder, load_images=False)
    counts = torch.zeros(2, 2)
    totals = torch.zeros(2)
    with torch.no_grad():
        for i in range(min(frames, len(ds))):
            batch = collate_frames([ds[i]])
            pred = net(network_input(batch, False), point_labels=batch.sem_labels).point_logits.argmax(1)
            for row, cls in enumerate(net.twins):
                mask = batch.sem_labels == cls
                totals[row] += mask.sum()
                for col, other in enumerate(net.twins):
                    counts[row, col] += (pred[mask] == other).sum()
    frac = counts / totals[:, None].clamp(min=1)
    return (f"truck -> truck {frac[0, 0]:.2f} / trailer {frac[0, 1]:.2f}; "
            f"trailer -> truck {frac[1, 0]:.2f} / trailer {frac[1, 1]:.2f}")


def term_gradient_norms(net: OracleNet, batches: list, cfg, loss_cfg: LossConfig) -> str:
    """Norm of the backbone gradient of each weighted loss term, per batch: which term trains the backbone."""
    params = [p for n, p in net.named_parameters() if n.startswith("backbone.")]
    lines = []
    for batch in batches:
        terms, _ = forward_loss(net, batch, cfg, loss_cfg)
        parts = {"semantic": terms.sem_ce + terms.sem_lovasz, "centre": loss_cfg.center_weight * terms.center,
                 "offset": loss_cfg.offset_weight * terms.offset}
        norms = {}
        for name, term in parts.items():
            grads = torch.autograd.grad(term, params, retain_graph=True, allow_unused=True)
            norms[name] = float(torch.sqrt(sum((g ** 2).sum() for g in grads if g is not None)))
        lines.append(", ".join(f"{k} {v:.2f}" for k, v in norms.items()))
    return "; ".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True, help="fusion_gain --work folder (shards, cached models)")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--amplitude", type=float, default=1.0, help="oracle size in per-channel standard deviations")
    parser.add_argument("--center-weight", type=float, default=100.0)
    parser.add_argument("--offset-weight", type=float, default=10.0)
    parser.add_argument("--from-scratch", action="store_true", help="random init instead of the stage-1 model")
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    # fusion_gain's stage 1: 1400 steps from scratch at the paper's loss weights.
    gain_args = fusion_gain.parse_args(["--work", str(args.work), "--init-steps", "0", "--steps", "1400",
                                        "--center-weight", "100", "--offset-weight", "10"])
    train_ds = ShardDataset(args.work / "shards_train", load_images=False, augment=AugmentConfig())
    classes = train_ds.manifest.classes
    cfg = fusion_gain.model_config(gain_args.baseline, classes, gain_args)
    names = classes["names"]
    torch.manual_seed(args.seed)
    ignore = int(classes["ignore_index"])
    net = OracleNet(cfg, args.amplitude, (names.index("truck"), names.index("trailer")), ignore)
    if not args.from_scratch:
        path = fusion_gain.cache_path(cfg, gain_args)
        if not path.is_file():
            raise SystemExit(f"{path}: no cached stage-1 model; run benchmarks/fusion_gain.py --work {args.work} "
                             "--skip-fused first (or pass --from-scratch)")
        net.load_state_dict(torch.load(path, map_location="cpu")["state_dict"])
    loss_cfg = LossConfig(ignore_index=ignore, center_weight=args.center_weight,
                          offset_weight=args.offset_weight)
    net.train()
    probe = [collate_frames([train_ds[(2 * i, i)], train_ds[(2 * i + 1, i)]]) for i in range(3)]
    print(f"backbone gradient norm per weighted loss term, 3 training batches: "
          f"{term_gradient_norms(net, probe, cfg, loss_cfg)}", flush=True)
    # fusion_gain's training loop (Adam 0.004, batch 2, x0.1 after 100/120 of the steps) at these weights.
    fit_args = fusion_gain.parse_args(["--work", str(args.work), "--steps", str(args.steps), "--every", "100",
                                       "--center-weight", str(args.center_weight),
                                       "--offset-weight", str(args.offset_weight)])
    fusion_gain.fit(net, cfg, train_ds, fit_args, args.seed, "oracle")
    start = "scratch" if args.from_scratch else "stage-1 model"
    print(f"oracle {args.amplitude} std, {args.steps} steps from the {start}, centre/offset weights "
          f"{args.center_weight:g}/{args.offset_weight:g}")
    for split in ("train", "held_out"):
        print(f"  {split:8s} (first 12 frames): {twin_confusion(net, args.work / f'shards_{split}', 12)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
