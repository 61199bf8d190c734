"""Parameter counts of the LCPS presets (meta-device build, no memory), next to the official network's.

Usage: ``python benchmarks/param_count.py [--family nuscenes]``. Prints one row per ablation preset,
the LiDAR-only model as the official code builds it (with the FOG branch), and the count per
top-level part of the full model next to the official part it maps to (``lcps_model.convert``).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections import Counter

import torch

from lcps_model.nn.config import ABLATION_ROWS, model_preset
from lcps_model.nn.network import LCPSNet

# Official ptBEVnet parameter counts (state-dict listing; BN buffers not counted). The official
# LiDAR-only build keeps the FOG branch; the attention's packed key bias (128) is inert and not a
# parameter here.
OFFICIAL = {"nuscenes": {"full": 77_740_564, "lidar-only": 65_812_312},
            "semantickitti": {"full": 77_751_319, "lidar-only": 65_822_683}}
PAPER_M = {"baseline": 65.9, "full": 77.7}  # paper appendix table (SemanticKITTI build)


def count(name: str, **changes) -> tuple[int, Counter]:
    """(total parameters, parameters per top-level part, e.g. 'fusion.image_branch') of a preset."""
    with torch.device("meta"):
        net = LCPSNet(dataclasses.replace(model_preset(name), **changes))
    parts: Counter = Counter()
    for key, prm in net.named_parameters():
        head = key.split(".")
        parts[".".join(head[:2]) if head[0] == "fusion" else head[0]] += prm.numel()
    return sum(parts.values()), parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--family", default="nuscenes", choices=("nuscenes", "semantickitti", "tiny"))
    args = parser.parse_args()
    official = OFFICIAL.get(args.family, {})
    print(f"{'preset':<34} {'params':>12} {'official':>12} {'paper (M)':>10}")
    for row in ABLATION_ROWS:
        total, _ = count(f"{args.family}-{row}")
        ref = f"{official['full']:,}" if row == "full" and official else "-"
        paper = f"{PAPER_M[row]:.1f}" if row in PAPER_M else "-"
        print(f"{args.family + '-' + row:<34} {total:>12,} {ref:>12} {paper:>10}")
    total, _ = count(f"{args.family}-baseline", use_fog=True)
    ref = f"{official['lidar-only']:,}" if official else "-"
    print(f"{args.family + '-baseline + FOG (official LiDAR)':<34} {total:>12,} {ref:>12} {'65.9':>10}")
    total, parts = count(f"{args.family}-full")
    print(f"\nparts of {args.family}-full:")
    for part, n in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"  {part:<26} {n:>12,}")
    print("\nfull + 128 (the inert attention key bias) = the official count" if official else "")


if __name__ == "__main__":
    main()
