"""Submanifold sparse ops against their dense PyTorch counterparts (float64, tight tolerance)."""

import pytest
import torch
import torch.nn.functional as F

from train.sparse import (ActiveSet, SparseIndexError, children_coords, children_transposed, patch_conv,
                          sparse_batch_norm, subm_conv)


def random_active(batch, h, w, frac, gen):
    mask = torch.rand(batch, h, w, generator=gen) < frac
    mask[0, 0, 0] = True  # never empty
    return mask, torch.nonzero(mask)  # nonzero is row-major [b, row, col]


@pytest.mark.parametrize("seed", range(6))
def test_subm_conv_matches_conv2d_forward_and_grads(seed):
    gen = torch.Generator().manual_seed(seed)
    batch, h, w = 1 + seed % 2, int(torch.randint(3, 12, (1,), generator=gen)), int(torch.randint(3, 12, (1,), generator=gen))
    cin, cout = int(torch.randint(1, 6, (1,), generator=gen)), int(torch.randint(1, 6, (1,), generator=gen))
    k = (1, 3, 5)[seed % 3]
    mask, coords = random_active(batch, h, w, [0.2, 0.5, 0.9][seed % 3], gen)
    active = ActiveSet(coords, batch, (h, w))
    x = torch.randn(coords.shape[0], cin, generator=gen, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(cout, cin, k, k, generator=gen, dtype=torch.float64, requires_grad=True)
    out = subm_conv(x, weight, active)

    xd = x.detach().clone().requires_grad_(True)
    wd = weight.detach().clone().requires_grad_(True)
    dense = torch.zeros(batch, h, w, cin, dtype=torch.float64).index_put((coords[:, 0], coords[:, 1], coords[:, 2]), xd)
    ref = F.conv2d(dense.permute(0, 3, 1, 2), wd, padding=k // 2)
    ref = ref[coords[:, 0], :, coords[:, 1], coords[:, 2]]
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)

    grad = torch.randn(out.shape, generator=gen, dtype=torch.float64)
    out.backward(grad)
    ref.backward(grad)
    torch.testing.assert_close(x.grad, xd.grad, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(weight.grad, wd.grad, rtol=1e-12, atol=1e-12)


def test_subm_conv_gradcheck():
    gen = torch.Generator().manual_seed(1)
    _, coords = random_active(2, 5, 6, 0.5, gen)
    active = ActiveSet(coords, 2, (5, 6))
    x = torch.randn(coords.shape[0], 2, generator=gen, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(3, 2, 3, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: subm_conv(a, b, active), (x, weight))


def test_inactive_neighbours_contribute_nothing():
    # One isolated site: its 3x3 conv output only sees its own centre tap.
    coords = torch.tensor([[0, 2, 2], [0, 0, 4]])
    active = ActiveSet(coords, 1, (5, 5))
    x = torch.tensor([[1.0], [100.0]], dtype=torch.float64)
    weight = torch.arange(9, dtype=torch.float64).view(1, 1, 3, 3)
    out = subm_conv(x, weight, active)
    assert out[0, 0] == 4.0 and out[1, 0] == 400.0


def test_batch_norm_uses_active_rows_only():
    bn = torch.nn.BatchNorm2d(3).double()
    x = torch.randn(40, 3, dtype=torch.float64) * 3 + 5
    y = sparse_batch_norm(x, bn)
    torch.testing.assert_close(y.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(bn.running_mean, 0.1 * x.mean(0))
    assert int(bn.num_batches_tracked) == 1
    bn.eval()
    torch.testing.assert_close(sparse_batch_norm(x, bn), (x - bn.running_mean) / torch.sqrt(bn.running_var + bn.eps))


def test_batch_norm_single_row_in_training_falls_back_to_running_stats():
    bn = torch.nn.BatchNorm2d(2)
    y = sparse_batch_norm(torch.ones(1, 2), bn)
    assert torch.allclose(y, torch.ones(1, 2) / (1 + bn.eps) ** 0.5) and int(bn.num_batches_tracked) == 0
    assert sparse_batch_norm(torch.zeros(0, 2), bn).shape == (0, 2)


def test_children_transposed_matches_conv_transpose2d():
    gen = torch.Generator().manual_seed(3)
    batch, h, w, cin, cout = 2, 4, 5, 3, 4
    _, parents = random_active(batch, h, w, 0.5, gen)
    split = torch.rand(parents.shape[0], generator=gen) < 0.6
    split[0] = True
    kids = children_coords(parents, split, (2 * h, 2 * w))
    px = torch.randn(parents.shape[0], cin, generator=gen, dtype=torch.float64)
    weight = torch.randn(cin, cout, 2, 2, generator=gen, dtype=torch.float64)
    parent_set = ActiveSet(parents, batch, (h, w))
    prow = parent_set.lookup(torch.stack([kids[:, 0], kids[:, 1] >> 1, kids[:, 2] >> 1], 1))
    pos = 2 * (kids[:, 1] & 1) + (kids[:, 2] & 1)
    out = children_transposed(px, prow, pos, weight)
    dense = torch.zeros(batch, h, w, cin, dtype=torch.float64)
    dense[parents[:, 0], parents[:, 1], parents[:, 2]] = px
    ref = F.conv_transpose2d(dense.permute(0, 3, 1, 2), weight, stride=2)[kids[:, 0], :, kids[:, 1], kids[:, 2]]
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    # Children: 4 per split parent, row-major, all inside split parents.
    assert kids.shape[0] == 4 * int(split.sum())
    key = (kids[:, 0] * 2 * h + kids[:, 1]) * 2 * w + kids[:, 2]
    assert torch.all(key[1:] > key[:-1])


@pytest.mark.parametrize("k,stride,pad", [(3, 1, 1), (4, 2, 1)])
def test_patch_conv_matches_conv2d(k, stride, pad):
    gen = torch.Generator().manual_seed(k)
    image = torch.randn(2, 3, 16, 24, generator=gen, dtype=torch.float64)
    weight = torch.randn(5, 3, k, k, generator=gen, dtype=torch.float64)
    ref_map = F.conv2d(image, weight, stride=stride, padding=pad)
    _, coords = random_active(2, ref_map.shape[2], ref_map.shape[3], 0.3, gen)
    out = patch_conv(image, coords, weight, stride, pad)
    torch.testing.assert_close(out, ref_map[coords[:, 0], :, coords[:, 1], coords[:, 2]], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("coords, match", [
    ([[0, 1, 1], [0, 1, 1]], "duplicated"),
    ([[0, 4, 0]], "outside the grid"),
    ([[0, 0], [0, 0], [0, 0]], r"\(N, 3\)")])
def test_active_set_rejects_bad_coords(coords, match):
    with pytest.raises(SparseIndexError, match=match):
        ActiveSet(torch.tensor(coords, dtype=torch.long), 1, (4, 4), level=2)


def test_chunked_gather_matmul_matches_conv2d(monkeypatch):
    import train.sparse as sp
    monkeypatch.setattr(sp, "CHUNK_BYTES", 1)  # 64-row chunks: several per call
    gen = torch.Generator().manual_seed(7)
    _, coords = random_active(2, 20, 20, 0.9, gen)
    active = ActiveSet(coords, 2, (20, 20))
    assert coords.shape[0] > 3 * 64
    x = torch.randn(coords.shape[0], 3, generator=gen, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(4, 3, 3, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    out = subm_conv(x, weight, active)
    dense = torch.zeros(2, 20, 20, 3, dtype=torch.float64).index_put((coords[:, 0], coords[:, 1], coords[:, 2]), x)
    ref = F.conv2d(dense.permute(0, 3, 1, 2), weight, padding=1)[coords[:, 0], :, coords[:, 1], coords[:, 2]]
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    g = torch.randn(out.shape, generator=gen, dtype=torch.float64)
    got = torch.autograd.grad(out, (x, weight), g)
    want = torch.autograd.grad(ref, (x, weight), g)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
