"""Parameter counts of the LCPS presets (meta-device build, no memory), next to the paper's figures.

Usage: ``python benchmarks/param_count.py [--family nuscenes]``. Prints one row per ablation preset
and the count per top-level part of the full model.
"""

from __future__ import annotations

import argparse
from collections import Counter

import torch

from lcps_model.config import ABLATION_ROWS, model_preset
from lcps_model.network import LCPSNet

PAPER_M = {"baseline": 65.9, "full": 77.7}  # paper appendix table (SemanticKITTI build)


def count(name: str) -> tuple[int, Counter]:
    """(total parameters, parameters per top-level part, e.g. 'fusion.image_branch') of a preset."""
    with torch.device("meta"):
        net = LCPSNet(model_preset(name))
    parts: Counter = Counter()
    for key, prm in net.named_parameters():
        head = key.split(".")
        parts[".".join(head[:2]) if head[0] == "fusion" else head[0]] += prm.numel()
    return sum(parts.values()), parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--family", default="nuscenes", choices=("nuscenes", "semantickitti", "tiny"))
    args = parser.parse_args()
    print(f"{'preset':<28} {'params (M)':>10} {'paper (M)':>10}")
    for row in ABLATION_ROWS:
        total, _ = count(f"{args.family}-{row}")
        paper = f"{PAPER_M[row]:.1f}" if row in PAPER_M else "-"
        print(f"{args.family + '-' + row:<28} {total / 1e6:>10.2f} {paper:>10}")
    total, parts = count(f"{args.family}-full")
    print(f"\nparts of {args.family}-full:")
    for part, n in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"  {part:<26} {n / 1e6:>10.3f} M")


if __name__ == "__main__":
    main()
