"""Rulebooks (per-kernel-offset index pairs) for submanifold, strided and inverse sparse convolution.

Geometry follows spconv 2.x. Kernel offsets are numbered row-major over ``(k0, k1, k2)``, matching
the flattening of the weight ``[C_out, k0, k1, k2, C_in]``. For offset ``k = (a, b, c)``:

- strided conv: input site ``i = o * stride - padding + k * dilation`` feeds output site ``o``;
  output sites are the grid sites of the dense conv output that receive >= 1 active input.
- submanifold conv (odd kernels, stride 1): ``i = o + (k - kernel // 2) * dilation``; output sites
  are the input sites, in the same order; ``padding`` is ignored (as in spconv).
- inverse conv: the strided rulebook with input and output swapped (``Rulebook.transposed``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Optional, Sequence

import torch

from lcps_model.nn.sparse.keys import DENSE_TABLE_MAX_CELLS, SiteLookup, decode_keys, encode_keys, grid_cells

Triple = tuple[int, int, int]


@dataclass(frozen=True)
class Rulebook:
    """Index pairs of one sparse convolution, grouped by kernel offset.

    Attributes:
        in_idx: (P,) int64 rows of the input features, offset-major.
        out_idx: (P,) int64 rows of the output features, aligned with ``in_idx``.
        counts: pairs per kernel offset (python ints, ``len == prod(kernel_size)``); offset ``k`` owns
            ``in_idx[sum(counts[:k]) : sum(counts[:k + 1])]``.
        center: offset whose pairs are the identity (submanifold conv): they are not stored in
            ``in_idx``/``out_idx`` (``counts[center] == 0``) and are applied as one dense matmul.
        indices: (N_in, 4) int32 input sites; ``out_indices``: (N_out, 4) int32 output sites.
        spatial_shape / out_spatial_shape: grid shapes (cells) of input and output.
        kernel_size, stride, padding, dilation: the convolution that produced the pairs.
        is_subm: True for submanifold rulebooks (reusable by later SubMConv3d with the same key).
        lookup: the site lookup of ``indices`` (submanifold rulebooks), kept so that other rulebooks
            over the same sites skip rebuilding it (at full resolution it is a grid-sized table).
    """

    in_idx: torch.Tensor
    out_idx: torch.Tensor
    counts: tuple[int, ...]
    center: Optional[int]
    indices: torch.Tensor
    out_indices: torch.Tensor
    spatial_shape: Triple
    out_spatial_shape: Triple
    kernel_size: Triple
    stride: Triple
    padding: Triple
    dilation: Triple
    is_subm: bool
    lookup: Optional[SiteLookup] = field(default=None, compare=False, repr=False)

    @property
    def pairs_per_offset(self) -> tuple[int, ...]:
        """Pairs of every kernel offset as spconv counts them: the identity pairs of a submanifold
        rulebook's centre offset (one per site) included."""
        if self.center is None:
            return self.counts
        n = int(self.indices.shape[0])
        return tuple(n if k == self.center else c for k, c in enumerate(self.counts))

    def transposed(self) -> "Rulebook":
        """The rulebook of the inverse convolution: pairs swapped, input and output sites swapped."""
        return Rulebook(
            in_idx=self.out_idx, out_idx=self.in_idx, counts=self.counts, center=self.center,
            indices=self.out_indices, out_indices=self.indices,
            spatial_shape=self.out_spatial_shape, out_spatial_shape=self.spatial_shape,
            kernel_size=self.kernel_size, stride=self.stride, padding=self.padding,
            dilation=self.dilation, is_subm=self.is_subm,
        )

    def restricted(self, kernel_size: Triple) -> "Rulebook":
        """This submanifold rulebook cut down to a smaller centred kernel (e.g. 3x3x3 -> 3x1x3).

        The pairs of every kept offset are copied unchanged, since a submanifold pair depends only
        on the offset's displacement, not on the kernel around it; the result equals
        :func:`build_subm_rulebook` for ``kernel_size`` without searching the sites again.

        Raises:
            ValueError: not a submanifold rulebook, or ``kernel_size`` is not odd and <= this one's.
        """
        if not self.is_subm or any(k % 2 == 0 or k > m for k, m in zip(kernel_size, self.kernel_size)):
            raise ValueError(f"cannot restrict a {'subm' if self.is_subm else 'strided'} rulebook of kernel "
                             f"{self.kernel_size} to {kernel_size}; need odd sizes <= the rulebook's")
        starts = [0]
        for c in self.counts:
            starts.append(starts[-1] + c)
        lo = [(m - k) // 2 for k, m in zip(kernel_size, self.kernel_size)]
        m1, m2 = self.kernel_size[1], self.kernel_size[2]
        parts_in, parts_out, counts = [], [], []
        for a, b, c in _kernel_offsets(kernel_size):
            src = ((a + lo[0]) * m1 + (b + lo[1])) * m2 + (c + lo[2])
            parts_in.append(self.in_idx[starts[src]:starts[src + 1]])
            parts_out.append(self.out_idx[starts[src]:starts[src + 1]])
            counts.append(self.counts[src])
        n_off = len(counts)
        return Rulebook(
            in_idx=torch.cat(parts_in), out_idx=torch.cat(parts_out), counts=tuple(counts),
            center=n_off // 2, indices=self.indices, out_indices=self.out_indices,
            spatial_shape=self.spatial_shape, out_spatial_shape=self.out_spatial_shape,
            kernel_size=tuple(kernel_size), stride=self.stride, padding=self.padding, dilation=self.dilation,
            is_subm=True, lookup=self.lookup,
        )


def _kernel_offsets(kernel_size: Triple) -> list[Triple]:
    return list(itertools.product(*(range(k) for k in kernel_size)))


def conv_output_shape(spatial_shape: Sequence[int], kernel_size: Triple, stride: Triple,
                      padding: Triple, dilation: Triple) -> Triple:
    """Dense conv output size per dim: ``(D + 2p - d (k - 1) - 1) // s + 1`` (cells)."""
    out = tuple(
        (int(d) + 2 * p - dl * (k - 1) - 1) // s + 1
        for d, k, s, p, dl in zip(spatial_shape, kernel_size, stride, padding, dilation)
    )
    if min(out) < 1:
        raise ValueError(
            f"SparseConv3d output grid would be empty: spatial_shape {list(spatial_shape)}, "
            f"kernel_size {kernel_size}, stride {stride}, padding {padding}, dilation {dilation} "
            f"give {list(out)}; use a larger grid or more padding"
        )
    return out  # type: ignore[return-value]


def build_subm_rulebook(indices: torch.Tensor, spatial_shape: Sequence[int], batch_size: int,
                        kernel_size: Triple, dilation: Triple,
                        dense_max_cells: int = DENSE_TABLE_MAX_CELLS,
                        lookup: Optional[SiteLookup] = None) -> Rulebook:
    """Rulebook of a submanifold conv (output sites = input sites, same row order).

    Args:
        indices: (N, 4) int32 ``[batch, i, j, k]`` unique sites inside the grid.
        spatial_shape: ``(D0, D1, D2)``; batch_size: number of samples.
        kernel_size: odd sizes per dim; dilation: cells per kernel step.
        dense_max_cells: grid-size threshold between dense table and sorted-key lookup.
        lookup: the lookup of these very sites from an earlier rulebook (``Rulebook.lookup``), or
            None to build it (which also checks that the sites are unique).
    """
    shape = tuple(int(s) for s in spatial_shape)
    coords = indices.long()
    keys = encode_keys(coords, shape)
    if lookup is None:
        lookup = SiteLookup(keys, grid_cells(shape, batch_size), dense_max_cells)
    offsets = _kernel_offsets(kernel_size)
    n_off = len(offsets)
    center = n_off // 2  # row-major index of (k0 // 2, k1 // 2, k2 // 2) for odd kernels
    strides_key = (shape[1] * shape[2], shape[2], 1)
    pairs: list[Optional[tuple[torch.Tensor, torch.Tensor]]] = [None] * n_off
    # Offset k and its mirror n_off - 1 - k have swapped pairs, so only half are searched.
    for k in range(center):
        delta = [(o - ks // 2) * dl for o, ks, dl in zip(offsets[k], kernel_size, dilation)]
        inside = None
        for dim, dd in enumerate(delta):
            if dd == 0:
                continue
            moved = coords[:, dim + 1] + dd
            ok = (moved >= 0) & (moved < shape[dim])
            inside = ok if inside is None else inside & ok
        query = keys + sum(dd * st for dd, st in zip(delta, strides_key))
        if inside is not None:
            query = torch.where(inside, query, torch.full_like(query, lookup.sentinel))
        found = lookup.find(query)
        out_rows = torch.nonzero(found >= 0).squeeze(1)
        in_rows = found[out_rows]
        pairs[k] = (in_rows, out_rows)
        pairs[n_off - 1 - k] = (out_rows, in_rows)
    empty = torch.empty(0, dtype=torch.long, device=indices.device)
    pairs[center] = (empty, empty)
    return Rulebook(
        in_idx=torch.cat([p[0] for p in pairs]), out_idx=torch.cat([p[1] for p in pairs]),
        counts=tuple(int(p[0].shape[0]) for p in pairs), center=center,
        indices=indices, out_indices=indices, spatial_shape=shape, out_spatial_shape=shape,
        kernel_size=kernel_size, stride=(1, 1, 1), padding=(0, 0, 0), dilation=dilation, is_subm=True,
        lookup=lookup,
    )


def build_conv_rulebook(indices: torch.Tensor, spatial_shape: Sequence[int], batch_size: int,
                        kernel_size: Triple, stride: Triple, padding: Triple, dilation: Triple,
                        dense_max_cells: int = DENSE_TABLE_MAX_CELLS, check_unique: bool = True) -> Rulebook:
    """Rulebook of a regular (strided) sparse conv; output sites sorted by (batch, i, j, k).

    Args as in :func:`build_subm_rulebook` plus ``stride`` and ``padding`` (cells per dim), and
    ``check_unique``: False skips the duplicate check, for sites an earlier rulebook already checked.
    Duplicated input sites raise ``ValueError`` (their sum would silently double).
    """
    shape = tuple(int(s) for s in spatial_shape)
    out_shape = conv_output_shape(shape, kernel_size, stride, padding, dilation)
    coords = indices.long()
    if check_unique:  # only the duplicate check is needed from the lookup; the table is not queried
        SiteLookup(encode_keys(coords, shape), grid_cells(shape, batch_size), dense_max_cells)
    out_keys_parts, in_rows_parts, counts = [], [], []
    batch = coords[:, 0]
    for off in _kernel_offsets(kernel_size):
        valid = None
        out_coord = []
        for dim in range(3):
            num = coords[:, dim + 1] + (padding[dim] - off[dim] * dilation[dim])
            o = torch.div(num, stride[dim], rounding_mode="floor")
            ok = (num >= 0) & (o < out_shape[dim])
            if stride[dim] != 1:
                ok &= num - o * stride[dim] == 0
            valid = ok if valid is None else valid & ok
            out_coord.append(o)
        rows = torch.nonzero(valid).squeeze(1)
        okey = ((batch[rows] * out_shape[0] + out_coord[0][rows]) * out_shape[1]
                + out_coord[1][rows]) * out_shape[2] + out_coord[2][rows]
        out_keys_parts.append(okey)
        in_rows_parts.append(rows)
        counts.append(int(rows.shape[0]))
    all_keys = torch.cat(out_keys_parts)
    uniq, out_rows = torch.unique(all_keys, sorted=True, return_inverse=True)
    return Rulebook(
        in_idx=torch.cat(in_rows_parts), out_idx=out_rows.long(), counts=tuple(counts), center=None,
        indices=indices, out_indices=decode_keys(uniq, out_shape), spatial_shape=shape,
        out_spatial_shape=out_shape, kernel_size=kernel_size, stride=stride, padding=padding,
        dilation=dilation, is_subm=False,
    )
