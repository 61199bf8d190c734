"""benchmarks/gpu_check.sh --dry-run: every step of the GPU check that needs no CUDA, on CPU.

The dry run skips the set-up and runs the same entry points (pytest on the CUDA-only tests, which
skip here; train_bench.py at batch 2 with inference; gpu_targets.py; the memory options, fp32 / bf16 x
checkpointing none / all) on the tiny presets.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_dry_run_runs_every_step_and_reports_targets(tmp_path: Path):
    env = {**os.environ, "PY": sys.executable, "LCPS_GPU_OUT": str(tmp_path), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(["bash", str(REPO / "benchmarks" / "gpu_check.sh"), "--dry-run"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = proc.stdout
    assert "dry run on CPU" in out and "skipped" in out  # the CUDA tests were collected and skipped
    results = json.loads((tmp_path / "train_bench.json").read_text())
    assert [(r["preset"], r["batch"], r["backend"]) for r in results] == [("tiny-baseline", 2, "torch"),
                                                                         ("tiny-full", 2, "torch")]
    for r in results:
        assert r["s_per_step"] > 0 and r["peak_MiB"] > 0 and r["infer_s_per_frame"] > 0 and r["points"] == 2 * 34720
    # One memory line and one inference line per case, each with a verdict; then one memory line
    # per memory-options case.
    verdicts = [line.split()[0] for line in out.splitlines() if line.split()[:1] in (["PASS"], ["FAIL"], ["MISSING"])]
    assert len(verdicts) == 4 + 4 and set(verdicts) <= {"PASS", "FAIL"}
    options = json.loads((tmp_path / "memory_options.json").read_text())
    assert [(r["precision"], r["checkpoint_activations"]) for r in options] == [
        ("fp32", "none"), ("fp32", "all"), ("bf16", "none"), ("bf16", "all")]
    assert all(r["s_per_step"] > 0 and r["peak_MiB"] > 0 for r in options)
    assert "memory options against the plain fp32 step" in out
    assert sum("bf16 checkpoint all" in line and "vs <= 7.0 GB" in line for line in out.splitlines()) == 1


def test_targets_report_missing_and_failed_cases(tmp_path: Path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps([
        {"preset": "p", "batch": 2, "frame": "random", "backend": "torch", "peak_MiB": 12000.0,
         "peak_kind": "cuda max_memory_allocated", "s_per_step": 1.0, "infer_s_per_frame": 0.1, "device": "G"},
        {"preset": "q", "batch": 2, "frame": "random", "backend": "spconv", "failed": ["OOM"]},
        {"preset": "r", "batch": 1, "frame": "random", "backend": "torch", "peak_MiB": 1.0, "peak_kind": "x",
         "s_per_step": 1.0, "device": "G"},
    ]))
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "gpu_targets.py"), str(path)],
                          capture_output=True, text=True, timeout=60)
    lines = proc.stdout.splitlines()
    # 12000 MiB = 12.6 GB > 10 GB: FAIL; 10 FPS > 8.3: PASS.
    assert lines[0].startswith("FAIL") and "12.58 GB" in lines[0]
    assert lines[1].startswith("PASS") and "10.0 FPS" in lines[1]
    assert lines[2].startswith("FAIL") and "did not run (OOM)" in lines[2]
    assert lines[3].startswith("MISSING")
    options = tmp_path / "o.json"
    options.write_text(json.dumps([
        {"preset": "p", "batch": 2, "frame": "random", "backend": "torch", "precision": "bf16",
         "checkpoint_activations": "all", "peak_MiB": 8000.0, "peak_kind": "k", "s_per_step": 1.0, "device": "G"},
        {"preset": "p", "batch": 2, "frame": "random", "backend": "torch", "precision": "fp32",
         "checkpoint_activations": "none", "peak_MiB": 8000.0, "peak_kind": "k", "s_per_step": 1.0, "device": "G"},
    ]))
    memory = subprocess.run([sys.executable, str(REPO / "benchmarks" / "gpu_targets.py"), str(options), "--no-inference"],
                            capture_output=True, text=True, timeout=60).stdout.splitlines()
    # 8000 MiB = 8.39 GB: over 7 GB with both memory options, under 10 GB for the plain step.
    assert len(memory) == 2 and memory[0].startswith("FAIL") and "vs <= 7.0 GB" in memory[0]
    assert memory[1].startswith("PASS") and "vs <= 10.0 GB" in memory[1]
    bad = subprocess.run([sys.executable, str(REPO / "benchmarks" / "gpu_targets.py"), str(tmp_path / "none.json")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "cannot read" in bad.stdout
