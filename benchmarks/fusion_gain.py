"""Does camera fusion help where only a camera can tell classes apart? Baseline vs fused LCPS, same budget.

Chain: lcps_prep.synth (nuScenes format, several scenes; truck and trailer are colour twins: same
shape, size and intensity, different colour, placed as mirrored couples so that both get the same
LiDAR point counts, SPEC §13) -> lcps_prep prep of the training scenes and of held-out scenes ->
stage 1: the LiDAR-only preset, ``--init-steps`` steps -> stage 2: the LiDAR-only and the fused
preset, both initialised from stage 1 (``lcps_model.train.warm_start``; the fused model's image
branch, fused Linear, PVP and FOG start fresh), ``--steps`` more steps each with the same frames,
augmentation and lr schedule -> evaluate both on the held-out scenes -> print PQ, PQ_th, PQ_st,
mIoU and the per-class PQ and IoU of the colour twins.

    .venv/bin/python benchmarks/fusion_gain.py [--init-steps 1400] [--steps 700] [--seed 0] \
        [--train-scenes 8] [--keyframes 6] [--width 480 --height 270] [--n-twins 6] [--work DIR]

``--init-steps 0`` trains both models from scratch for ``--steps`` instead. ``--seed`` seeds stage 2
(fresh modules, frame order, augmentation), ``--init-seed`` stage 1. Every stage uses the default
loss, the official effective loss (``lcps_model.losses``, preset ``paper``); ``--center-weight`` /
``--offset-weight`` change its centre / offset weights in stage 2 (the earlier network, with small
BEV heads and the masked offset loss, needed 10 / 1 there; docs/fusion.md). Both models are the
tiny preset on a 120x90x16 grid with a wider
backbone (``--backbone-in-dim 32 --backbone-channels 16 32 64 64 128``) and a LeakyReLU in front of
it (``--compress-negative-slope 0.1``); docs/fusion.md has the runs behind each choice. Generated
data and shards are cached in --work (delete it after changing the data options), and so are the
trained models (``--work/models``, keyed by a hash of the model config and the training options;
``--retrain`` ignores them).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path

import torch

from lcps_model.config import ModelConfig, model_preset
from lcps_model.data import AugmentConfig, ShardDataset, collate_frames
from lcps_model.evaluate import evaluate_dataset
from lcps_model.losses import LossConfig
from lcps_model.network import LCPSNet
from lcps_model.train.config import TrainConfig
from lcps_model.train.schedule import step_decay
from lcps_model.train.step import forward_loss
from lcps_model.train.warm_start import warm_start

TRAIN_SCENES = ("scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077",
                "scene-1094", "scene-1100")
HELD_OUT_SCENES = ("scene-0103", "scene-0916")
TWINS = ("truck", "trailer")


def make_shards(args: argparse.Namespace) -> tuple[Path, Path]:
    """Generate the scenes once and prep the training and held-out shard folders (cached in --work)."""
    from lcps_prep.config import PrepConfig
    from lcps_prep.prep import run_prep
    from lcps_prep.synth import SynthConfig, generate_nuscenes

    train_scenes = TRAIN_SCENES[:args.train_scenes]
    held_out = HELD_OUT_SCENES[:args.val_scenes]
    root = args.work / "synth"
    cfg = dataclasses.replace(SynthConfig.preset("test"), seed=args.seed, scenes=train_scenes + held_out,
                              keyframes_per_scene=args.keyframes, width=args.width, height=args.height,
                              lidar_sweeps=False, camera_sweeps=False, azimuth_steps=args.azimuth_steps,
                              n_far=args.n_far, n_twins=args.n_twins, write_truth_images=False)
    if not (root / "synth_manifest.json").is_file():
        summary = generate_nuscenes(cfg, root, overwrite=True)
        print(f"generated {len(cfg.scenes)} scenes x {cfg.keyframes_per_scene} keyframes at {cfg.width}x{cfg.height} "
              f"in {summary.seconds:.0f} s; colour twins {summary.colour_twins}", flush=True)
    folders = []
    for name, scenes in (("train", train_scenes), ("held_out", held_out)):
        out = args.work / f"shards_{name}"
        if not (out / "manifest.json").is_file():
            run_prep(PrepConfig(dataset="nuscenes", root=str(root), version=cfg.version, scenes=scenes,
                                compensation=not args.no_compensation), out, progress=False)
        folders.append(out)
    return folders[0], folders[1]


def twin_counts(folder: Path) -> str:
    """'truck 12,345 points / 67 instances, trailer ...' over the frames of a shard folder (instances
    counted per frame, as the evaluation sees them)."""
    ds = ShardDataset(folder, load_images=False)
    names = ds.manifest.classes["names"]
    points = {t: 0 for t in TWINS}
    instances = {t: 0 for t in TWINS}
    for i in range(len(ds)):
        sample = ds[i]
        for t in TWINS:
            mask = sample.sem == names.index(t)
            points[t] += int(mask.sum())
            instances[t] += int(torch.unique(sample.inst[mask]).numel())
    return ", ".join(f"{t} {points[t]:,} points / {instances[t]} instances" for t in TWINS)


def model_config(preset: str, classes: dict, args: argparse.Namespace) -> ModelConfig:
    """The preset with the shards' classes (as lcps-train builds it) and the benchmark's grid, widths
    and activation; LayerScale only where there is a PVP, so the baseline's cache key ignores it."""
    cfg = TrainConfig(model=preset).model_config(classes)
    extra = {"pvp_layer_scale": args.pvp_layer_scale or None} if cfg.fusion == "pvp" else {}
    return dataclasses.replace(cfg, grid=dataclasses.replace(cfg.grid, shape=tuple(args.grid)),
                               compress_negative_slope=args.compress_negative_slope,
                               backbone_in_dim=args.backbone_in_dim,
                               backbone_channels=tuple(args.backbone_channels), **extra)


def cache_path(cfg: ModelConfig, args: argparse.Namespace) -> Path:
    """--work/models/<fusion>-<hash>.pt, the hash over the model config and every training option."""
    train = {k: str(getattr(args, k)) for k in ("steps", "batch_size", "lr", "decay_at", "seed", "image_lr_scale",
                                                  "image_weights")}
    if (args.center_weight, args.offset_weight) != (100.0, 10.0):  # absent at the paper's weights (older caches)
        train["loss"] = f"{args.center_weight},{args.offset_weight}"
    if args.init_steps:  # absent otherwise, so models cached before the option keep their names
        train["init_steps"] = str(args.init_steps)
        if args.init_seed:
            train["init_seed"] = str(args.init_seed)
    key = hashlib.sha1(json.dumps([dataclasses.asdict(cfg), train], sort_keys=True).encode()).hexdigest()[:12]
    return args.work / "models" / f"{cfg.fusion}-sara{int(cfg.sara)}-fog{int(cfg.use_fog)}-{key}.pt"


def train_model(preset: str, cfg: ModelConfig, train_ds: ShardDataset, args: argparse.Namespace,
                init: dict | None = None) -> LCPSNet:
    """``preset`` built with weight seed ``args.seed`` (warm-started from ``init`` when given) and
    trained by :func:`fit`; after a warm start the frame order comes from another seed than the run
    that produced ``init``, so the second stage sees new draws."""
    torch.manual_seed(args.seed)  # weight init: the same seed for both models
    net = LCPSNet(cfg, image_weights=args.image_weights if cfg.uses_images else None).train()
    if init is not None:
        print("  " + warm_start(net, init, source="the stage-1 baseline").summary(), flush=True)
    return fit(net, cfg, train_ds, args, args.seed + (1_000_003 if init is not None else 0), preset)


def fit(net: LCPSNet, cfg: ModelConfig, train_ds: ShardDataset, args: argparse.Namespace, order_seed: int,
        name: str) -> LCPSNet:
    """Adam (image branch at ``lr * image_lr_scale``), ``args.steps`` steps of ``args.batch_size``
    frames drawn with ``order_seed``, augmentation as in training, loss with ``args``' centre / offset
    weights; returns ``net`` in eval mode."""
    loss_cfg = LossConfig(ignore_index=int(train_ds.manifest.classes["ignore_index"]),
                          center_weight=args.center_weight, offset_weight=args.offset_weight)
    net.train()
    image = [p for n, p in net.named_parameters() if n.startswith("fusion.image_branch.")]
    rest = [p for n, p in net.named_parameters() if not n.startswith("fusion.image_branch.")]
    groups = [{"params": rest}] + ([{"params": image, "lr": args.lr * args.image_lr_scale}] if image else [])
    optimizer = torch.optim.Adam(groups, lr=args.lr)
    # The paper's schedule scaled to the run: lr x 0.1 after 100 of 120 "epochs" (SPEC §6).
    scheduler = step_decay(optimizer, args.steps, args.decay_at, 0.1)
    order = torch.Generator().manual_seed(order_seed)
    tic = time.perf_counter()
    for step in range(1, args.steps + 1):
        frames = torch.randint(0, len(train_ds), (args.batch_size,), generator=order).tolist()
        seeds = torch.randint(0, 2**31 - 1, (args.batch_size,), generator=order).tolist()
        batch = collate_frames([train_ds[(f, s)] for f, s in zip(frames, seeds)])
        terms, _ = forward_loss(net, batch, cfg, loss_cfg)
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        optimizer.step()
        scheduler.step()
        if step % args.every == 0 or step == args.steps:
            print(f"  {name} step {step}/{args.steps} loss {float(terms.total.detach()):.3f} "
                  f"({(time.perf_counter() - tic) / step:.2f} s/step)", flush=True)
    return net.eval()


def trained(preset: str, train_dir: Path, args: argparse.Namespace, init: dict | None) -> LCPSNet:
    """The preset trained with ``args`` (from ``init`` when given), from the model cache when it holds it."""
    images = model_preset(preset).uses_images
    train_ds = ShardDataset(train_dir, load_images=images, augment=AugmentConfig())
    cfg = model_config(preset, train_ds.manifest.classes, args)
    path = cache_path(cfg, args)
    print(f"{preset}: train {len(train_ds)} frames; {args.steps} steps x {args.batch_size} frames"
          + (f" after {args.init_steps} warm-start steps" if args.init_steps else ""), flush=True)
    if path.is_file() and not args.retrain:
        net = LCPSNet(cfg)
        net.load_state_dict(torch.load(path, map_location="cpu")["state_dict"])
        print(f"  {preset}: loaded the model trained earlier with the same options from {path} "
              "(--retrain to train again)", flush=True)
        return net.eval()
    net = train_model(preset, cfg, train_ds, args, init)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"config": dataclasses.asdict(cfg), "state_dict": net.state_dict()}, path)
    return net


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The benchmark's options (also used by benchmarks/backbone_oracle.py to find the cached models)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("/tmp/lcps_fusion_gain"))
    parser.add_argument("--baseline", default="tiny-baseline", help="LiDAR-only model preset")
    parser.add_argument("--fused", default="tiny-full", help="fused model preset")
    parser.add_argument("--steps", type=int, default=700, help="training steps of each model (stage 2)")
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--lr", type=float, default=0.004)
    parser.add_argument("--decay-at", type=float, default=100 / 120,
                        help="fraction of the steps after which lr drops 10x (the paper: 100 of 120 epochs; 1: never)")
    parser.add_argument("--center-weight", type=float, default=100.0,
                        help="weight of the centre-heatmap MSE in stage 2 (paper: 100, which stage 1 always uses)")
    parser.add_argument("--offset-weight", type=float, default=10.0,
                        help="weight of the offset L1 in stage 2 (paper: 10, which stage 1 always uses)")
    parser.add_argument("--every", type=int, default=25, help="print the loss every N steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--grid", type=int, nargs=3, default=[120, 90, 16], metavar=("R", "P", "Z"),
                        help="grid replacing the preset's (the tiny 60x45x8 cells are coarser than many objects)")
    parser.add_argument("--compress-negative-slope", type=float, default=0.1,
                        help="LeakyReLU slope before the backbone (ModelConfig.compress_negative_slope; 0: ReLU)")
    parser.add_argument("--backbone-in-dim", type=int, default=32,
                        help="width of the Linear + ReLU between the voxel features and the backbone (tiny: 8)")
    parser.add_argument("--backbone-channels", type=int, nargs=5, default=[16, 32, 64, 64, 128],
                        help="the five Cylinder3D widths (tiny: 8 16 32 32 64)")
    parser.add_argument("--train-scenes", type=int, default=8)
    parser.add_argument("--val-scenes", type=int, default=2)
    parser.add_argument("--keyframes", type=int, default=6, help="keyframes per scene")
    parser.add_argument("--width", type=int, default=480, help="original camera width (stored at 0.4)")
    parser.add_argument("--height", type=int, default=270)
    parser.add_argument("--azimuth-steps", type=int, default=720)
    parser.add_argument("--n-far", type=int, default=10, help="far thing objects per scene (few LiDAR points)")
    parser.add_argument("--n-twins", type=int, default=6, help="extra colour twins per scene at 15-40 m")
    parser.add_argument("--no-compensation", action="store_true", help="prep without ACPA compensation")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (1: a busy shared CPU stalls multi-threaded ops for seconds)")
    parser.add_argument("--pvp-layer-scale", type=float, default=0.0,
                        help="initial LayerScale of PVP's attention term (ModelConfig.pvp_layer_scale); 0: none, "
                             "the paper's plain residual")
    parser.add_argument("--image-lr-scale", type=float, default=1.0, help="image-branch learning rate / --lr")
    parser.add_argument("--retrain", action="store_true",
                        help="train even when --work/models holds a model trained with the same options")
    parser.add_argument("--skip-baseline", action="store_true", help="train and evaluate the fused model only")
    parser.add_argument("--init-seed", type=int, default=0,
                        help="seed of the stage-1 baseline (--seed then seeds stage 2 only: the fresh modules' init, "
                             "the frame order and the augmentation)")
    parser.add_argument("--prep-only", action="store_true", help="generate and prep the data, print the twin counts")
    parser.add_argument("--skip-fused", action="store_true", help="train and evaluate the baseline only")
    parser.add_argument("--init-steps", type=int, default=1400,
                        help="warm start: train the baseline this many steps first (stage 1, cached), then train "
                             "both models --steps more from its weights (the fused model's image branch, fused "
                             "Linear and PVP start fresh)")
    parser.add_argument("--image-weights", type=Path, default=None, help="local torchvision resnet18 state dict")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)

    train_dir, held_dir = make_shards(args)
    for name, folder in (("training", train_dir), ("held-out", held_dir)):
        print(f"{name} frames: {twin_counts(folder)}", flush=True)
    if args.prep_only:
        return 0
    rows = []
    init = None
    if args.init_steps:
        # Stage 1 always uses the paper's loss weights.
        stage1 = argparse.Namespace(**{**vars(args), "steps": args.init_steps, "init_steps": 0, "seed": args.init_seed,
                                       "center_weight": 100.0, "offset_weight": 10.0})
        print(f"stage 1: {args.baseline} for {args.init_steps} steps; both models then start from it", flush=True)
        init = trained(args.baseline, train_dir, stage1, None).state_dict()
    presets = [p for p, skip in ((args.baseline, args.skip_baseline), (args.fused, args.skip_fused)) if not skip]
    rows = []
    for preset in presets:
        tic = time.perf_counter()
        net = trained(preset, train_dir, args, init)
        held_ds = ShardDataset(held_dir, load_images=net.cfg.uses_images)
        result = evaluate_dataset(net, held_ds, torch.device("cpu"), progress=False)
        rows.append((preset, result, time.perf_counter() - tic))

    print(f"\n{'model':<16} {'PQ':>6} {'PQ_th':>6} {'PQ_st':>6} {'mIoU':>6} " +
          " ".join(f"{'PQ_' + t:>10}" for t in TWINS) + " " + " ".join(f"{'IoU_' + t:>11}" for t in TWINS)
          + f" {'minutes':>8}")
    for preset, res, seconds in rows:
        twins = " ".join(f"{100 * res.per_class[t]['pq']:>10.1f}" for t in TWINS) + " " + \
            " ".join(f"{100 * res.per_class[t]['iou']:>11.1f}" for t in TWINS)
        print(f"{preset:<16} {100 * res.pq:>6.1f} {100 * res.pq_th:>6.1f} {100 * res.pq_st:>6.1f} "
              f"{100 * res.miou:>6.1f} {twins} {seconds / 60:>8.1f}")
    if len(rows) < 2:
        return 0
    (_, base, _), (_, fused, _) = rows
    gain = {t: fused.per_class[t]["pq"] - base.per_class[t]["pq"] for t in TWINS}
    print("colour-twin PQ gain (fused - baseline): " + ", ".join(f"{t} {100 * g:+.1f}" for t, g in gain.items()))
    return 0 if all(g > 0 for g in gain.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
