"""Model-only training step time and peak memory of LCPSNet (prints figures; no data loading).

A step is forward + a synthetic loss (CE on voxels, MSE center, L1 offset, BCE FOG) + backward +
Adam step, on random LiDAR-like frames of 32 beams x 1085 azimuths = 34,720 points (the nuScenes
LIDAR_TOP layout, SPEC §13): beams from +10.67 to -30.67 degrees hit a ground plane 1.8 m below
the sensor or a random obstacle, whichever is nearer.

Each (preset, batch) case runs in a fresh subprocess so that its peak memory is its own: on CPU
the peak is the growth of the process's max RSS (``resource.getrusage``) over the RSS after the
model and inputs exist; on CUDA ``torch.cuda.max_memory_allocated``.

Usage: python benchmarks/train_bench.py [--presets tiny nuscenes-baseline] [--batches 1 2] [--steps 2]
       [--warmup 1] [--device cpu] [--threads N] [--fog]
The nuScenes preset takes minutes per step on a 2-core CPU: use --steps 1 --warmup 0 there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import subprocess
import sys
import time

import torch
import torch.nn.functional as F

from lcps_model.batch import PointBatch
from lcps_model.config import model_preset
from lcps_model.network import LCPSNet

BEAMS, AZIMUTHS = 32, 1085


def lidar_frame(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(34720, 3) float32 xyz (LiDAR frame, metres) and (34720,) float32 intensity in [0, 1)."""
    elev = torch.deg2rad(torch.linspace(10.67, -30.67, BEAMS))[:, None].expand(BEAMS, AZIMUTHS)
    azim = torch.linspace(-math.pi, math.pi, AZIMUTHS + 1)[:-1][None, :].expand(BEAMS, AZIMUTHS)
    ground = torch.where(elev < 0, 1.8 / torch.tan(-elev).clamp_min(1e-3), torch.full_like(elev, 1e3))
    obstacle = 2.0 + 98.0 * torch.rand(BEAMS, AZIMUTHS, generator=gen) ** 2
    rng = torch.minimum(ground, obstacle).clamp(max=100.0).flatten()
    e, a = elev.flatten(), azim.flatten()
    xyz = torch.stack((rng * e.cos() * a.cos(), rng * e.cos() * a.sin(), rng * e.sin()), dim=1)
    return xyz.float(), torch.rand(xyz.shape[0], generator=gen)


def make_batch(batch_size: int, gen: torch.Generator) -> PointBatch:
    frames = [lidar_frame(gen) for _ in range(batch_size)]
    index = torch.cat([torch.full((f[0].shape[0],), i, dtype=torch.int64) for i, f in enumerate(frames)])
    return PointBatch(torch.cat([f[0] for f in frames]), torch.cat([f[1] for f in frames]), index, batch_size)


def max_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB


def run_case(preset: str, batch_size: int, steps: int, warmup: int, device: str, fog: bool) -> dict:
    """Time ``steps`` training steps after ``warmup`` untimed ones; returns the figures as a dict."""
    gen = torch.Generator().manual_seed(0)
    cfg = dataclasses.replace(model_preset(preset), use_fog=fog)
    net = LCPSNet(cfg).to(device).train()
    opt = torch.optim.Adam(net.parameters(), lr=4e-3)
    batch = make_batch(batch_size, gen).to(device)
    r, p, _ = cfg.grid.shape
    center_t = torch.rand(batch_size, 1, r, p, generator=gen).to(device)
    offset_t = torch.randn(batch_size, 2, r, p, generator=gen).to(device)

    def step() -> int:
        out = net(batch)
        labels = torch.randint(0, cfg.num_classes, (out.voxel_logits.shape[0],), generator=gen).to(device)
        loss = (F.cross_entropy(out.voxel_logits, labels) + 100 * F.mse_loss(out.center, center_t)
                + 10 * F.l1_loss(out.offset, offset_t))
        if out.fog is not None:
            loss = loss + F.binary_cross_entropy_with_logits(out.fog, center_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return int(out.voxel_logits.shape[0])

    cuda = device.startswith("cuda")
    rss0 = max_rss_bytes()
    for _ in range(warmup):  # allocator and thread-pool start-up; rulebooks are rebuilt every step
        step()
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    for _ in range(steps):
        voxels = step()
    if cuda:
        torch.cuda.synchronize()
    seconds = (time.perf_counter() - start) / steps
    peak = torch.cuda.max_memory_allocated() if cuda else max_rss_bytes() - rss0
    return {
        "preset": preset, "batch": batch_size, "points": batch.num_points, "voxels": voxels,
        "params_M": round(sum(p.numel() for p in net.parameters()) / 1e6, 2),
        "s_per_step": round(seconds, 3), "peak_MiB": round(peak / 2**20, 1),
        "peak_kind": "cuda max_memory_allocated" if cuda else "max RSS growth", "device": device,
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["tiny", "nuscenes-baseline"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--steps", type=int, default=2, help="timed steps")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps before the timed ones")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    parser.add_argument("--fog", action="store_true", help="include the FOG head")
    parser.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.single:
        print(json.dumps(run_case(args.presets[0], args.batches[0], args.steps, args.warmup, args.device, args.fog)))
        return
    print(f"{'preset':<10} {'batch':>5} {'points':>7} {'voxels':>7} {'params M':>8} "
          f"{'s/step':>7} {'peak MiB':>9}  (device, threads, peak measure)")
    for preset in args.presets:
        for b in args.batches:
            cmd = [sys.executable, __file__, "--single", "--presets", preset, "--batches", str(b),
                   "--steps", str(args.steps), "--warmup", str(args.warmup), "--device", args.device,
                   "--threads", str(args.threads)]
            if args.fog:
                cmd.append("--fog")
            res = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
            print(f"{res['preset']:<10} {res['batch']:>5} {res['points']:>7} {res['voxels']:>7} "
                  f"{res['params_M']:>8} {res['s_per_step']:>7} {res['peak_MiB']:>9}  "
                  f"({res['device']}, {res['threads']}, {res['peak_kind']})")


if __name__ == "__main__":
    main()
