#!/usr/bin/env bash
# GPU check, from the repository alone on a bare GPU machine (about 5-8 minutes):
#   1. set-up: a venv with a CUDA build of torch, the project, and spconv matching torch's CUDA;
#   2. the CUDA-only tests: spconv vs the pure-torch sparse backend, forward and backward;
#   3. a nuScenes-size training step (random LiDAR-like frames, 34,720 points each) of
#      nuscenes-baseline and nuscenes-full at batch 2, with spconv and with the pure-torch backend:
#      s/step and peak memory (torch.cuda.max_memory_allocated); inference per frame (batch 1);
#   4. the targets: training peak <= 10 GB (half of the official 20-22 GB per GPU at batch 2) and
#      inference faster than the paper's 8.3 FPS;
#   5. the memory options (docs/training.md): nuscenes-full at batch 2, fp32 / fp16 / bf16 x
#      activation checkpointing none / all, spconv and pure torch: peak memory and s/step of each,
#      against the plain fp32 step and against the target (<= 7 GB with both options, a third of the
#      official 20-22 GB).
#
# Usage: bash benchmarks/gpu_check.sh [--dry-run]
#   --dry-run: no set-up and no CUDA: the same steps and Python entry points on CPU with the tiny
#              presets and 72x128 images (what the test suite runs), using PY (default .venv/bin/python);
#              the memory options there: tiny-baseline, fp32 / bf16 (fp16 is CUDA only) x none / all.
# Environment: LCPS_GPU_VENV (default .venv-gpu), LCPS_WHEELS (a folder of wheels for an offline
#   machine: pip installs from it with --no-index), LCPS_TORCH_INDEX (a pip index URL holding CUDA
#   builds of torch, for a machine whose default torch 2.13.0 is a CPU build), LCPS_GPU_OUT (results
#   folder, default gpu_check_out).
set -euo pipefail
cd "$(dirname "$0")/.."

DRY=0
if [[ "${1:-}" == "--dry-run" ]]; then DRY=1; elif [[ -n "${1:-}" ]]; then
  echo "usage: bash benchmarks/gpu_check.sh [--dry-run]" >&2; exit 2
fi
OUT_DIR=${LCPS_GPU_OUT:-gpu_check_out}
mkdir -p "$OUT_DIR"
T0=$(date +%s)
say() { echo "[gpu_check +$(( $(date +%s) - T0 ))s] $*"; }

if [[ $DRY == 1 ]]; then
  PY=${PY:-.venv/bin/python}
  say "dry run on CPU with $PY (no set-up, tiny presets, torch backend)"
else
  VENV=${LCPS_GPU_VENV:-.venv-gpu}
  PIP_SRC=()
  if [[ -n "${LCPS_WHEELS:-}" ]]; then PIP_SRC=(--no-index --find-links "$LCPS_WHEELS"); fi
  if python3 -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null; then
    # A machine image with a CUDA torch already installed (often with no network): reuse it.
    python3 -m venv --system-site-packages "$VENV"
    PY=$VENV/bin/python
    say "set-up: reusing the preinstalled torch $($PY -c 'import torch; print(torch.__version__)') (venv $VENV with system site-packages)"
  else
    python3 -m venv "$VENV"
    PY=$VENV/bin/python
    $PY -m pip install --quiet --upgrade pip "${PIP_SRC[@]}" || true
    # PyPI's default torch 2.13.0 wheel for Linux x86_64 is a CUDA build (the Makefile's CPU build
    # comes from a local file on the CPU machines); take it, or the index named in LCPS_TORCH_INDEX.
    if [[ -n "${LCPS_TORCH_INDEX:-}" ]]; then
      $PY -m pip install --quiet torch==2.13.0 --index-url "$LCPS_TORCH_INDEX"
      say "set-up: installed torch==2.13.0 from LCPS_TORCH_INDEX"
    else
      $PY -m pip install --quiet "${PIP_SRC[@]}" torch==2.13.0
      say "set-up: installed torch==2.13.0 (pip's default build)"
    fi
  fi
  if ! $PY -m pip install --quiet "${PIP_SRC[@]}" -e '.[test]'; then
    # Offline with the dependencies already present (the machine image): the project alone.
    $PY -m pip install --quiet --no-deps --no-build-isolation -e . \
      || { echo "[gpu_check] cannot install the project into $VENV; see pip's message above" >&2; exit 1; }
    say "set-up: project installed without dependencies (pip could not resolve them; using those present)"
  fi
  TORCH_CUDA=$($PY -c 'import torch; print(torch.version.cuda or "")')
  if ! $PY -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)'; then
    echo "[gpu_check] torch $($PY -c 'import torch; print(torch.__version__)') in $VENV sees no CUDA device" \
         "(${TORCH_CUDA:+built for CUDA $TORCH_CUDA}${TORCH_CUDA:-a CPU build}); on a GPU machine with a CPU build," \
         "remove $VENV and set LCPS_TORCH_INDEX to a pip index of CUDA builds of torch 2.13.0" >&2
    exit 1
  fi
  # spconv 2.x wheels are per CUDA minor; a cu12x wheel runs under any CUDA 12/13 driver and beside
  # torch's own CUDA runtime. Newest on PyPI: spconv-cu126 (2.3.8); spconv-cu118 for CUDA 11.8.
  case "$TORCH_CUDA" in
    12.*|13.*) SPCONV_PKG=spconv-cu126 ;;
    11.8*) SPCONV_PKG=spconv-cu118 ;;
    *) SPCONV_PKG="" ;;
  esac
  if $PY -c 'import spconv.pytorch' 2>/dev/null; then
    say "set-up: spconv already importable ($($PY -m pip show spconv 2>/dev/null | sed -n 's/^Version: //p' || true))"
  elif [[ -n "$SPCONV_PKG" ]] && $PY -m pip install --quiet "${PIP_SRC[@]}" "$SPCONV_PKG"; then
    say "set-up: installed $SPCONV_PKG for torch's CUDA $TORCH_CUDA"
  else
    say "set-up: spconv NOT installed (torch CUDA '$TORCH_CUDA', package '${SPCONV_PKG:-none}'); spconv rows are skipped"
  fi
  $PY -c 'import torch; print("[gpu_check] device:", torch.cuda.get_device_name(0), "| torch", torch.__version__, "CUDA", torch.version.cuda)'
fi

HAS_SPCONV=0
if [[ $DRY == 0 ]] && $PY -c 'import spconv.pytorch' 2>/dev/null; then HAS_SPCONV=1; fi

say "CUDA-only tests (spconv vs pure torch, forward and backward; skipped where CUDA or spconv is missing)"
$PY -m pytest -q -rs tests/lcps_model/test_sparse_spconv.py \
  tests/lcps_model/test_sparse_api.py::test_spconv_parity_and_checkpoint_exchange \
  tests/lcps_model/test_sparse_conv.py::test_cuda_torch_backend_matches_cpu || say "tests FAILED (continuing with the timings)"

if [[ $DRY == 1 ]]; then
  BENCH=(--device cpu --presets tiny-baseline tiny-full --batches 2 --frames random --backend torch
         --steps 1 --warmup 0 --no-levels --infer --infer-reps 1 --image-hw 72 128)
else
  BACKENDS=(torch)
  if [[ $HAS_SPCONV == 1 ]]; then BACKENDS=(spconv torch); fi
  BENCH=(--device cuda --presets nuscenes-baseline nuscenes-full --batches 2 --frames random
         --backend "${BACKENDS[@]}" --steps 3 --warmup 2 --infer)
fi
say "training step and inference: benchmarks/train_bench.py ${BENCH[*]}"
PYTHONPATH=benchmarks $PY benchmarks/train_bench.py "${BENCH[@]}" --json "$OUT_DIR/train_bench.json"

say "targets"
$PY benchmarks/gpu_targets.py "$OUT_DIR/train_bench.json"

if [[ $DRY == 1 ]]; then
  MEM=(--device cpu --presets tiny-baseline --batches 2 --frames random --backend torch --precision fp32 bf16
       --checkpoint-activations none all --steps 1 --warmup 0 --no-levels)
else
  MEM=(--device cuda --presets nuscenes-full --batches 2 --frames random --backend "${BACKENDS[@]}"
       --precision fp32 fp16 bf16 --checkpoint-activations none all --steps 3 --warmup 2 --no-levels)
fi
say "memory options: benchmarks/train_bench.py ${MEM[*]}"
PYTHONPATH=benchmarks $PY benchmarks/train_bench.py "${MEM[@]}" --json "$OUT_DIR/memory_options.json"
say "memory targets"
$PY benchmarks/gpu_targets.py "$OUT_DIR/memory_options.json" --no-inference
say "done; figures in $OUT_DIR/train_bench.json and $OUT_DIR/memory_options.json"
