"""Check train_bench.py's JSON figures against the GPU targets and print one line per figure.

Targets: training peak memory at batch 2 at most half of the official 20-22 GB per GPU (so <= 10
GB, half of the lower end) for the plain fp32 step, and at most a third (<= 7 GB) with the memory
options (bf16 / fp16 together with activation checkpointing; docs/training.md); inference faster
than the paper's 8.3 frames per second. Prints PASS / FAIL / MISSING per case; exits 0 (the script
reports, it does not gate), or 2 when the JSON file cannot be read.

Usage: python benchmarks/gpu_targets.py RESULTS.json [--no-inference]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

MEMORY_LIMIT_GB = 10.0  # half of the official 20 GB (lower end of 20-22 GB) per GPU at batch 2
OPTIONS_MEMORY_LIMIT_GB = 7.0  # a third of the official 20-22 GB, with mixed precision + checkpointing
PAPER_FPS = 8.3


def check(results: list[dict], inference: bool = True) -> list[str]:
    """One line per case and target: ``PASS``/``FAIL``/``MISSING`` with the figure and the target
    (``inference`` False: no inference lines, for runs of the memory options alone)."""
    lines = []
    for r in results:
        precision, ck = r.get("precision", "fp32"), r.get("checkpoint_activations", "none")
        options = precision != "fp32" and ck != "none"
        name = f"{r['preset']} batch {r['batch']} {r['frame']} backend {r['backend']}"
        if "precision" in r:
            name += f" {precision} checkpoint {ck}"
        if r.get("failed"):
            lines.append(f"FAIL    {name}: the case did not run ({' '.join(r['failed'])})")
            continue
        device = r.get("device", "?")
        if r["batch"] == 2:
            gb = r["peak_MiB"] * 2**20 / 1e9
            limit = OPTIONS_MEMORY_LIMIT_GB if options else MEMORY_LIMIT_GB
            verdict = "PASS" if gb <= limit else "FAIL"
            lines.append(f"{verdict:<7} {name}: training peak {gb:.2f} GB ({r['peak_kind']}) vs <= "
                         f"{limit:.1f} GB; {r['s_per_step']:.3f} s/step [{device}]")
        if not inference:
            continue
        if "infer_s_per_frame" in r:
            fps = 1.0 / r["infer_s_per_frame"]
            verdict = "PASS" if fps > PAPER_FPS else "FAIL"
            lines.append(f"{verdict:<7} {name}: inference {fps:.1f} FPS ({r['infer_s_per_frame'] * 1e3:.1f} "
                         f"ms/frame) vs > {PAPER_FPS} FPS [{device}]")
        else:
            lines.append(f"MISSING {name}: no inference figure (run train_bench.py with --infer)")
    return lines


def main() -> None:
    args = sys.argv[1:]
    inference = "--no-inference" not in args
    args = [a for a in args if a != "--no-inference"]
    if len(args) != 1:
        sys.exit("usage: python benchmarks/gpu_targets.py RESULTS.json [--no-inference]")
    path = Path(args[0])
    try:
        results = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        print(f"{path}: cannot read train_bench.py results ({err}); run train_bench.py --json {path} first")
        sys.exit(2)
    for line in check(results, inference):
        print(line)


if __name__ == "__main__":
    main()
