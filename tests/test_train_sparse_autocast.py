"""The sparse convolution under autocast (mixed precision): the custom autograd Function must take
the autocast dtype like the built-in convolutions do, forward and backward.

CPU autocast (bfloat16) stands in for CUDA float16 here: both go through the same code path.
"""

import torch

from train.sparse import ActiveSet, subm_conv


def test_subm_conv_runs_in_the_autocast_dtype_and_backpropagates():
    gen = torch.Generator().manual_seed(0)
    coords = torch.nonzero(torch.rand(2, 9, 11, generator=gen) < 0.5)
    active = ActiveSet(coords, 2, (9, 11))
    x = torch.randn(coords.shape[0], 8, generator=gen, requires_grad=True)
    weight = torch.randn(16, 8, 3, 3, generator=gen, requires_grad=True)
    reference = subm_conv(x, weight, active)

    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = subm_conv(x, weight, active)
    assert out.dtype == torch.bfloat16
    # bfloat16 keeps 8 bits of mantissa: agreement to about 1 % of the output scale.
    torch.testing.assert_close(out.float(), reference, rtol=0.05, atol=0.05 * reference.abs().max().item())

    out.float().sum().backward()
    assert x.grad is not None and x.grad.dtype == torch.float32 and torch.isfinite(x.grad).all()
    assert weight.grad is not None and weight.grad.dtype == torch.float32 and weight.grad.abs().sum() > 0
