"""Tests for uwdepth.refine.blocks: encoder strides/channels, UIB residual rule, decoder output."""

import pytest
import torch

from uwdepth.refine.blocks import UIB, Decoder, Encoder, make_divisible


def test_make_divisible():
    assert make_divisible(32 * 0.5) == 16
    assert make_divisible(96 * 0.75) == 72
    assert make_divisible(3) == 8


@pytest.mark.parametrize("width", [0.5, 1.0])
def test_encoder_strides_and_channels(width):
    enc = Encoder(3, width=width).eval()
    x = torch.rand(1, 3, 64, 96)
    feats = enc(x)
    assert len(feats) == 5
    for f, s, c in zip(feats, (2, 4, 8, 16, 32), enc.channels):
        assert f.shape == (1, c, 64 // s, 96 // s)
    assert enc.channels == ([32, 32, 64, 96, 128] if width == 1.0 else [16, 16, 32, 48, 64])


def test_encoder_odd_size_and_prior_channels():
    enc = Encoder(5, width=0.5).eval()
    feats = enc(torch.rand(2, 5, 50, 70))
    assert feats[-1].shape[0] == 2 and feats[-1].shape[1] == enc.channels[-1]


def test_encoder_rejects_bad_shape():
    with pytest.raises(ValueError, match="B, C, H, W"):
        Encoder(3)(torch.rand(3, 32, 32))


def test_uib_residual_only_when_shape_kept():
    assert UIB(16, 16, stride=1).residual
    assert not UIB(16, 24, stride=1).residual
    assert not UIB(16, 16, stride=2).residual
    y = UIB(16, 24, stride=2, start_k=5, mid_k=0)(torch.rand(1, 16, 16, 16))
    assert y.shape == (1, 24, 8, 8)


@pytest.mark.parametrize("channels,stride", [((32, 24, 16, 16), 4), ((32, 24, 16, 16, 8), 2)])
def test_decoder_output_stride(channels, stride):
    enc = Encoder(3, width=0.5).eval()
    dec = Decoder(enc.channels, channels=channels, conv="separable").eval()
    out = dec(enc(torch.rand(1, 3, 64, 80)))
    assert dec.out_stride == stride
    assert out.shape == (1, channels[-1], 64 // stride, 80 // stride)


def test_decoder_full_conv_and_errors():
    dec = Decoder([8, 8, 8, 8, 8], channels=(8, 8), conv="full")
    feats = [torch.rand(1, 8, 32 // s, 32 // s) for s in (1, 2, 4, 8, 16)]
    assert dec(feats).shape == (1, 8, 4, 4)
    with pytest.raises(ValueError):
        Decoder([8, 8, 8], channels=(8, 8))
    with pytest.raises(ValueError):
        Decoder([8] * 5, channels=(8, 8), conv="fancy")
