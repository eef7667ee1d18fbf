"""Submanifold sparse convolutions on one quadtree level, in plain PyTorch.

The active sites of a level are rows of a feature matrix `(N, C)`; their positions are `coords (N, 3)
int64 [b, row, col]` on the level grid `(B, H_l, W_l)`.  An index grid (-1 where inactive) turns a
k x k neighbourhood into a row index per tap, with the extra row N standing for "inactive" (a zero
row), so a convolution is one gather plus one matmul.  The backward pass is again a gather plus a
matmul (the neighbour relation is symmetric), never a scatter-add, so results are deterministic on
CPU and CUDA alike.  Weights keep `nn.Conv2d` / `nn.ConvTranspose2d` layouts, so a dense network with
the same parameter names computes the same function when every site is active.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from train.errors import TrainError

__all__ = ["ActiveSet", "subm_conv", "sparse_linear", "sparse_batch_norm", "children_transposed",
           "children_coords", "gather_dense", "patch_conv", "SparseIndexError"]


class SparseIndexError(TrainError, ValueError):
    """Coordinates that do not fit their level grid (out of range, duplicated, orphaned)."""


class ActiveSet:
    """The active sites of one level and their neighbour tables, computed once and shared by every
    convolution of that level.

    coords: (N, 3) int64 [b, row, col]; batch_size B; grid (H_l, W_l) cells.
    """

    def __init__(self, coords: Tensor, batch_size: int, grid: tuple[int, int], level: int = -1):
        if coords.dim() != 2 or coords.shape[1] != 3:
            raise SparseIndexError(f"level {level}: coords must be (N, 3) [b, row, col], got {tuple(coords.shape)}")
        self.coords = coords.long()
        self.batch_size, self.grid, self.level = int(batch_size), (int(grid[0]), int(grid[1])), level
        self._neighbours: dict[int, Tensor] = {}
        self.index = self._index_grid()

    @property
    def num_sites(self) -> int:
        return int(self.coords.shape[0])

    def _index_grid(self) -> Tensor:
        """(B, H_l, W_l) int64: row of each active site, -1 elsewhere (validates the coords)."""
        b, r, c = self.coords.unbind(1)
        (h, w), n = self.grid, self.num_sites
        if n and (b.min() < 0 or b.max() >= self.batch_size or r.min() < 0 or r.max() >= h
                  or c.min() < 0 or c.max() >= w):
            raise SparseIndexError(f"level {self.level}: coords outside the grid "
                                   f"(B={self.batch_size}, H={h}, W={w})")
        index = torch.full((self.batch_size, h, w), -1, dtype=torch.long, device=self.coords.device)
        rows = torch.arange(n, device=self.coords.device)
        index[b, r, c] = rows
        if n and not torch.equal(index[b, r, c], rows):
            raise SparseIndexError(f"level {self.level}: duplicated coords")
        return index

    def lookup(self, coords: Tensor) -> Tensor:
        """(M,) int64: the row of each `[b, row, col]` in `coords (M, 3)`, -1 where inactive."""
        return self.index[coords[:, 0], coords[:, 1], coords[:, 2]]

    def neighbours(self, k: int) -> Tensor:
        """(N, k*k) int64 row of each tap (row-major over (dy, dx)), N where inactive or off-grid."""
        if k not in self._neighbours:
            self._neighbours[k] = self._build_neighbours(k)
        return self._neighbours[k]

    def _build_neighbours(self, k: int) -> Tensor:
        if k % 2 != 1:
            raise ValueError(f"submanifold kernels must be odd, got {k}")
        p, dev = k // 2, self.coords.device
        # Padding the grid with -1 makes off-grid taps inactive, like zero padding in F.conv2d.
        padded = F.pad(self.index, (p, p, p, p), value=-1)
        offs = torch.arange(k, device=dev)
        dy, dx = offs.repeat_interleave(k), offs.repeat(k)
        b, r, c = self.coords.unbind(1)
        nbr = padded[b[:, None], r[:, None] + dy[None, :], c[:, None] + dx[None, :]]
        return torch.where(nbr < 0, torch.full_like(nbr, self.num_sites), nbr)


# Rows per gather-matmul chunk: the gathered block of a chunk stays near 8 MiB, so it is reused from
# the allocator's cache (no fresh pages to fault in) and stays in cache for the matmul.
CHUNK_BYTES = 8 << 20


def _chunks(n: int, row_bytes: int) -> tuple[range, int]:
    step = max(64, CHUNK_BYTES // max(row_bytes, 1))
    return range(0, n, step), step


def _pad_zero_row(x: Tensor) -> Tensor:
    """x (N, C) with a zero row appended at index N, the row an inactive neighbour reads."""
    return torch.cat([x, x.new_zeros(1, x.shape[1])])


def _gather_mm(x: Tensor, rows: Tensor, wmat: Tensor) -> Tensor:
    """gather(x, rows) @ wmat without materialising all of it: x (N, C), rows (M, K) with N = zero row,
    wmat (K*C, C_out) -> (M, C_out).  Chunks of rows, each one index_select and one matmul."""
    padded, out = _pad_zero_row(x), x.new_empty(rows.shape[0], wmat.shape[1])
    starts, step = _chunks(rows.shape[0], rows.shape[1] * x.shape[1] * x.element_size())
    for s in starts:
        r = rows[s:s + step]
        torch.mm(padded.index_select(0, r.reshape(-1)).view(r.shape[0], -1), wmat, out=out[s:s + step])
    return out


def _gather_t_mm(x: Tensor, rows: Tensor, grad: Tensor) -> Tensor:
    """gather(x, rows)^T @ grad, summed chunk by chunk in a fixed order: (K*C, C_out)."""
    padded = _pad_zero_row(x)
    acc = x.new_zeros(rows.shape[1] * x.shape[1], grad.shape[1])
    starts, step = _chunks(rows.shape[0], rows.shape[1] * x.shape[1] * x.element_size())
    for s in starts:
        r = rows[s:s + step]
        # Out-of-place addmm: FlopCounterMode counts aten.addmm, not the in-place addmm_.
        acc = torch.addmm(acc, padded.index_select(0, r.reshape(-1)).view(r.shape[0], -1).t(), grad[s:s + step])
    return acc


class _SubmConv(torch.autograd.Function):
    """out = gather(x, nbr) @ W; backward: grad_x = gather(grad, flip(nbr)) @ W^T, grad_W = cols^T @ grad."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, nbr: Tensor) -> Tensor:
        cout, cin, k, _ = weight.shape
        wmat = weight.permute(2, 3, 1, 0).reshape(k * k * cin, cout)
        ctx.save_for_backward(x, weight, nbr)
        # The gathered columns are not saved: recomputing them in backward costs one gather and
        # keeps training memory at the size of the features, not 9x that.
        return _gather_mm(x, nbr, wmat)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        x, weight, nbr = ctx.saved_tensors
        cout, cin, k, _ = weight.shape
        grad = grad.contiguous()
        grad_x = grad_w = None
        if ctx.needs_input_grad[0]:
            # Site j sees site i at tap t exactly when i sees j at tap K-1-t (offsets are mirrored),
            # so the transpose is a gather with the taps reversed: no scatter-add.
            wt = weight.permute(2, 3, 0, 1).reshape(k * k * cout, cin)
            grad_x = _gather_mm(grad, nbr.flip(1), wt)
        if ctx.needs_input_grad[1]:
            gw = _gather_t_mm(x, nbr, grad)
            grad_w = gw.view(k, k, cin, cout).permute(3, 2, 0, 1).contiguous()
        return grad_x, grad_w, None


def subm_conv(x: Tensor, weight: Tensor, active: ActiveSet) -> Tensor:
    """Submanifold convolution (stride 1, 'same'): x (N, C_in), weight (C_out, C_in, k, k) -> (N, C_out).

    Equals F.conv2d(dense(x), weight, padding=k//2) read at the active sites, where dense(x) is zero
    at inactive cells.  No bias (every conv here is followed by batch norm).
    """
    k = weight.shape[-1]
    if k == 1:
        return sparse_linear(x, weight)
    device = x.device.type
    if torch.is_autocast_enabled(device):
        # A custom autograd Function is invisible to autocast: cast both operands to the autocast
        # dtype ourselves (the casts are autograd ops, so gradients come back in each one's dtype).
        dtype = torch.get_autocast_dtype(device)
        x, weight = x.to(dtype), weight.to(dtype)
    return _SubmConv.apply(x, weight, active.neighbours(k))


def sparse_linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """A 1x1 convolution on active rows: x (N, C_in), weight (C_out, C_in, 1, 1) -> (N, C_out)."""
    w = weight.reshape(weight.shape[0], -1)
    return F.linear(x, w, bias)


def sparse_batch_norm(x: Tensor, bn: nn.BatchNorm2d) -> Tensor:
    """Batch norm of x (N, C) with the statistics of the active rows only, using bn's parameters and
    running buffers (so the dense twin's BatchNorm2d state loads unchanged).

    A training batch of fewer than 2 active rows has no variance; it is normalised with the running
    statistics instead of failing (a quadtree level can be nearly empty).
    """
    use_batch = bn.training and x.shape[0] > 1
    momentum = 0.0 if bn.momentum is None else bn.momentum
    if use_batch and bn.track_running_stats:
        bn.num_batches_tracked.add_(1)
        if bn.momentum is None:
            momentum = 1.0 / float(bn.num_batches_tracked)
    return F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, use_batch, momentum, bn.eps)


def children_transposed(parent_x: Tensor, parent_row: Tensor, child_pos: Tensor, weight: Tensor) -> Tensor:
    """Sparse 2x2 stride-2 transposed convolution: features of the requested children.

    parent_x (M, C_in); for each child, parent_row (N,) its parent's row and child_pos (N,) in 0..3
    (2 * (row & 1) + (col & 1)); weight (C_in, C_out, 2, 2) in nn.ConvTranspose2d layout.
    Returns (N, C_out).  Only parents that have children are multiplied (one matmul), never a dense map.
    """
    cin, cout = weight.shape[:2]
    if parent_row.numel() == 0:
        return parent_x.new_zeros(0, cout)
    uniq, inverse = torch.unique(parent_row, return_inverse=True)
    wmat = weight.permute(0, 2, 3, 1).reshape(cin, 4 * cout)
    block = (parent_x.index_select(0, uniq) @ wmat).view(-1, cout)
    return block.index_select(0, inverse * 4 + child_pos)


def children_coords(coords: Tensor, split: Tensor, grid: tuple[int, int]) -> Tensor:
    """The 4 children of the nodes where `split` (N,) bool is true, row-major per batch item.

    coords (N, 3) [b, row, col] at level l -> (4 * split.sum(), 3) at level l - 1 whose grid is `grid`.
    """
    p = coords[split]
    dy = torch.tensor([0, 0, 1, 1], device=coords.device)
    dx = torch.tensor([0, 1, 0, 1], device=coords.device)
    kids = torch.stack([p[:, 0:1].expand(-1, 4), 2 * p[:, 1:2] + dy, 2 * p[:, 2:3] + dx], dim=2).reshape(-1, 3)
    key = (kids[:, 0] * grid[0] + kids[:, 1]) * grid[1] + kids[:, 2]
    return kids[torch.argsort(key)]


def gather_dense(fmap: Tensor, coords: Tensor) -> Tensor:
    """fmap (B, C, H, W) read at coords (N, 3) [b, row, col] -> (N, C)."""
    return fmap[coords[:, 0], :, coords[:, 1], coords[:, 2]]


def patch_conv(image: Tensor, coords: Tensor, weight: Tensor, stride: int, padding: int) -> Tensor:
    """F.conv2d(image, weight, stride=stride, padding=padding) evaluated only at coords (N, 3).

    image (B, C_in, H, W) dense; weight (C_out, C_in, k, k).  The k x k input windows of the active
    sites are gathered (zero outside the image) and multiplied in one matmul -> (N, C_out).
    """
    cout, cin, k, _ = weight.shape
    padded = F.pad(image, (padding,) * 4).permute(0, 2, 3, 1)  # (B, H + 2p, W + 2p, C_in)
    offs = torch.arange(k, device=image.device)
    b, r, c = coords.unbind(1)
    rows = (r * stride)[:, None, None] + offs[None, :, None]
    cols = (c * stride)[:, None, None] + offs[None, None, :]
    patches = padded[b[:, None, None], rows, cols].reshape(coords.shape[0], k * k * cin)
    return patches @ weight.permute(2, 3, 1, 0).reshape(k * k * cin, cout)
