"""Count the convolution work of a network pass and price it at this machine's GEMM rate.

Forward hooks on every sparse conv module the network holds (``SubMConv3d``, ``SparseConv3d``,
``SparseInverseConv3d``: anything derived from the package's conv base) and on the dense
``nn.Conv1d/2d``, ``nn.ConvTranspose2d`` and ``nn.Linear`` layers record, per call: the level (input
grid), sites in and out, the rulebook's pairs per kernel offset (spconv's count: the submanifold
centre offset holds one pair per site) and the widths. A training step costs three times the
forward GEMM FLOPs (forward, input gradient, weight gradient).

The floor of a level is its FLOPs at the rate this machine reaches on one large GEMM of the same
widths (``gemm_rate``): the time gather-GEMM-scatter would take if gathers, scatters and small
GEMMs were free. Used by ``train_bench.py``; works on any network built from these modules.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass, field

import torch
from torch import nn

from lcps_model.nn.sparse import Rulebook
from lcps_model.nn.sparse.modules import _SparseConvBase

DENSE_TYPES = (nn.Conv1d, nn.Conv2d, nn.ConvTranspose2d, nn.Linear)


@dataclass
class ConvCall:
    """One convolution call: ``level`` is the input grid ("D0xD1xD2") or "dense"."""

    level: str
    kind: str
    kernel: tuple[int, ...]
    c_in: int
    c_out: int
    sites_in: int
    sites_out: int
    pairs: tuple[int, ...]  # per kernel offset; (sites,) for 1x1x1 and dense layers (rows)
    fwd_flops: int

    @property
    def step_flops(self) -> int:
        return 3 * self.fwd_flops


@dataclass
class ConvCounter:
    """Hooks that append a :class:`ConvCall` per conv call while attached (``attach`` / ``detach``)."""

    calls: list[ConvCall] = field(default_factory=list)
    handles: list = field(default_factory=list)

    def attach(self, net: nn.Module) -> "ConvCounter":
        for mod in net.modules():
            if isinstance(mod, _SparseConvBase):
                self.handles.append(mod.register_forward_hook(self._sparse_hook))
            elif isinstance(mod, DENSE_TYPES):
                self.handles.append(mod.register_forward_hook(self._dense_hook))
        return self

    def detach(self) -> None:
        for h in self.handles:
            h.remove()
        self.handles.clear()

    def _sparse_hook(self, mod, inputs, output) -> None:
        x = inputs[0]
        cached = None if mod.inverse or mod.indice_key is None else output.indice_dict.get(mod.indice_key)
        rulebook = cached if isinstance(cached, Rulebook) else mod.rulebook(x)
        n_in, n_out = int(x.indices.shape[0]), int(output.indices.shape[0])
        pairs = (n_in,) if rulebook is None else rulebook.pairs_per_offset
        kind = {"subm": "subm", "inverse": "inverse", "conv": "strided"}[mod.kind]
        self.calls.append(ConvCall("x".join(str(d) for d in x.spatial_shape), kind, mod.kernel_size,
                                   mod.in_channels, mod.out_channels, n_in, n_out, pairs,
                                   2 * mod.in_channels * mod.out_channels * sum(pairs)))

    def _dense_hook(self, mod, inputs, output) -> None:
        x = inputs[0]
        if isinstance(mod, nn.Linear):
            rows = x.numel() // mod.in_features
            c_in, c_out, kernel = mod.in_features, mod.out_features, (1,)
            flops = 2 * rows * c_in * c_out
        elif isinstance(mod, nn.ConvTranspose2d):
            kernel = tuple(mod.kernel_size)
            c_in, c_out = mod.in_channels, mod.out_channels // mod.groups
            rows = x.numel() // mod.in_channels
            flops = 2 * rows * mod.in_channels * c_out * math.prod(kernel)
        else:
            kernel = tuple(mod.kernel_size)
            c_in, c_out = mod.in_channels // mod.groups * math.prod(kernel), mod.out_channels
            rows = output.numel() // mod.out_channels
            flops = 2 * rows * c_in * c_out
        self.calls.append(ConvCall("dense", type(mod).__name__, kernel, c_in, c_out, rows, rows, (rows,), flops))


def gemm_rate(k: int, n: int, device: torch.device, rows: int = 16384, repeats: int = 3) -> tuple[float, float]:
    """GFLOP/s of ``(rows, k) @ (k, n)`` float32 into a preallocated output, best of ``repeats``, per
    wall-clock second and per second of this process's CPU time (which other jobs on a shared
    machine disturb much less; on CUDA both are wall-clock)."""
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(rows, k, generator=gen).to(device)
    b = torch.randn(k, n, generator=gen).to(device)
    out = torch.empty(rows, n, device=device)
    best_wall = best_cpu = math.inf
    for _ in range(repeats + 1):  # the first one warms up
        if device.type == "cuda":
            torch.cuda.synchronize()
        wall, cpu = time.perf_counter(), time.process_time()
        torch.mm(a, b, out=out)
        if device.type == "cuda":
            torch.cuda.synchronize()
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, max(time.process_time() - cpu, 1e-9) if device.type != "cuda" else best_wall)
    flops = 2 * rows * k * n
    return flops / best_wall / 1e9, flops / best_cpu / 1e9


def module_widths(net: nn.Module) -> set[tuple[int, int]]:
    """The GEMM widths (K, N) of every conv / linear module of ``net``, as :class:`ConvCall` has them."""
    out = set()
    for mod in net.modules():
        if isinstance(mod, _SparseConvBase):
            out.add((mod.in_channels, mod.out_channels))
        elif isinstance(mod, nn.Linear):
            out.add((mod.in_features, mod.out_features))
        elif isinstance(mod, nn.ConvTranspose2d):
            out.add((mod.in_channels, mod.out_channels // mod.groups))
        elif isinstance(mod, DENSE_TYPES):
            out.add((mod.in_channels // mod.groups * math.prod(mod.kernel_size), mod.out_channels))
    return out


def gemm_rates(widths: set[tuple[int, int]], device: torch.device,
               best: dict[tuple[int, int], tuple[float, float]] | None = None) -> dict[tuple[int, int], tuple[float, float]]:
    """(wall, CPU-time) GFLOP/s of one large GEMM per width, each the larger of this measurement and
    ``best`` (measure before and after a step and keep the better: on a shared machine the floor is
    what the machine can reach)."""
    out = dict(best or {})
    for k, n in sorted(widths):
        # Wide K (dense convs: C_in x kernel) with fewer rows keeps each measurement short.
        rows = 16384 if k * n <= 512 * 512 else 4096
        wall, cpu = gemm_rate(k, n, device, rows=rows)
        old_wall, old_cpu = out.get((k, n), (0.0, 0.0))
        out[(k, n)] = (max(wall, old_wall), max(cpu, old_cpu))
    return out


def floor_seconds(calls: list[ConvCall], rates: dict[tuple[int, int], tuple[float, float]],
                  cpu: bool = False) -> dict[str, float]:
    """Per level, the step FLOPs priced at the large-GEMM rate of each call's widths (seconds of
    wall-clock time, or of CPU time with ``cpu``)."""
    out: dict[str, float] = defaultdict(float)
    for c in calls:
        out[c.level] += c.step_flops / (rates[(c.c_in, c.c_out)][1 if cpu else 0] * 1e9)
    return dict(out)


def profile_seconds(prof: torch.profiler.profile, prefix: str) -> dict[str, float]:
    """Total CPU seconds of the ``record_function`` ranges named ``prefix + level``, per level."""
    out: dict[str, float] = defaultdict(float)
    for evt in prof.key_averages():
        if evt.key.startswith(prefix):
            out[evt.key[len(prefix):]] += evt.cpu_time_total / 1e6
    return dict(out)
