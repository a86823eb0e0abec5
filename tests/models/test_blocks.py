"""models/blocks.py: the RQ-VAE's 1D blocks: group counts, ResNet and attention blocks, resampling."""

from __future__ import annotations

import torch

from speech_gestures.models.blocks import ConvAttnBlock, Downsample, ResnetBlock, Upsample, num_groups


def test_group_norm_groups_divide_channels() -> None:
    assert num_groups(256) == 32 and num_groups(64) == 32 and num_groups(16) == 16 and num_groups(48) == 24
    assert num_groups(36) == 18
    block = ResnetBlock(12, 20)
    assert block.norm1.num_groups == 12 and block.norm2.num_groups == 20
    assert ConvAttnBlock(8)(torch.randn(2, 8, 5)).shape == (2, 8, 5)


def test_downsample_halves_and_upsample_doubles_time_and_blocks_keep_it() -> None:
    """F frames -> F / 2 -> F / 4 slots and back: the RQ-VAE's frame counts (T = F / 4)."""
    torch.manual_seed(0)
    x = torch.randn(2, 8, 16)  # (B, C, L)
    down = Downsample(8)(x)
    assert down.shape == (2, 8, 8)
    assert Downsample(8)(down).shape == (2, 8, 4)
    up = Upsample(8)(down)
    assert up.shape == (2, 8, 16)
    # Nearest-neighbour repeat before the conv: with the conv an identity tap, frames 2i and 2i+1 are equal.
    ident = Upsample(8)
    with torch.no_grad():
        ident.conv.weight.zero_()
        ident.conv.bias.zero_()
        ident.conv.weight[:, :, 1] = torch.eye(8)
    y = ident(down)
    assert torch.equal(y[..., 0::2], down) and torch.equal(y[..., 1::2], down)
    # A ResNet block that changes the width projects its shortcut; one that keeps it adds x itself.
    wide = ResnetBlock(8, 12)
    assert wide(x).shape == (2, 12, 16)
    same = ResnetBlock(8).eval()
    with torch.no_grad():
        same.conv2.weight.zero_()
        same.conv2.bias.zero_()
        assert torch.equal(same(x), x)  # the residual branch silenced: only the identity shortcut is left
