"""The FCN-8s network on its own: shapes, strides, initialisation, upsampling."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from novelmap_segmenter_fcn.network import (
    LAYER_NAMES,
    LAYER_STRIDES,
    FCN8s,
    GeneratorDropout,
    bilinear_kernel,
    build_fcn8s,
    empty_fcn8s,
    scaled_channels,
)

torch.set_num_threads(1)
TINY = {"width": 0.0625, "dropout": 0.0}


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_layer_table_is_vgg16():
    convs = [n for n in LAYER_NAMES if n.startswith("conv")]
    assert len(convs) == 13
    assert convs[0] == "conv1_1" and convs[-1] == "conv5_3"
    assert [LAYER_STRIDES[f"pool{b}"] for b in range(1, 6)] == [2, 4, 8, 16, 32]
    assert LAYER_STRIDES["conv5_1"] == 16
    assert LAYER_STRIDES["conv1_2"] == 1


@pytest.mark.parametrize("batch_norm", [False, True])
def test_width_one_has_vgg16_channels(batch_norm):
    # Built on meta: no memory, just the shapes.
    with torch.device("meta"):
        net = FCN8s(3, 5, width=1.0, batch_norm=batch_norm)
    channels = [
        net.stages[f"conv{b}_{i}"].conv.out_channels
        for b, i in ((1, 2), (2, 2), (3, 3), (4, 3), (5, 3))
    ]
    assert channels == [64, 128, 256, 512, 512]
    assert net.fc6.conv.out_channels == 4096
    convs = sum(
        p.numel()
        for name, p in net.named_parameters()
        if name.startswith("stages.") and ".conv." in name
    )
    # VGG-16's 13 convolutions hold 14,714,688 parameters, 4,224 of them
    # biases, which batch norm makes redundant (its shift takes their role).
    assert convs == (14_710_464 if batch_norm else 14_714_688)


@pytest.mark.parametrize("width,expected", [(1.0, 64), (0.125, 8), (0.01, 1)])
def test_scaled_channels(width, expected):
    assert scaled_channels(64, width) == expected


@pytest.mark.parametrize("size", [(64, 64), (96, 128), (32, 160)])
@pytest.mark.parametrize("upsampling", ["learned", "bilinear"])
@pytest.mark.parametrize("bands", [3, 6])
def test_logits_at_input_size(size, upsampling, bands):
    net = build_fcn8s(bands, 4, gen(), upsampling=upsampling, **TINY).eval()
    x = torch.randn(2, bands, *size, generator=gen(1))
    logits, feats = net(x, features=["conv5_1", "pool3"])
    assert logits.shape == (2, 4, *size)
    assert feats["conv5_1"].shape[-2:] == (size[0] // 16, size[1] // 16)
    assert feats["pool3"].shape[-2:] == (size[0] // 8, size[1] // 8)


@pytest.mark.parametrize("layer", LAYER_NAMES)
def test_every_layer_has_its_stride(layer):
    net = build_fcn8s(3, 2, gen(), **TINY).eval()
    with torch.no_grad():
        out = net.encode(torch.zeros(1, 3, 64, 96), layer)
    stride = LAYER_STRIDES[layer]
    assert out.shape[-2:] == (64 // stride, 96 // stride)
    assert (out >= 0).all()  # post-ReLU activations (pools of them too)


def test_encode_equals_forward_features():
    net = build_fcn8s(3, 2, gen(), **TINY).eval()
    x = torch.randn(2, 3, 64, 64, generator=gen(3))
    with torch.no_grad():
        _, feats = net(x, features=["conv3_2"])
        assert torch.equal(net.encode(x, "conv3_2"), feats["conv3_2"])


def test_unknown_layer_and_bad_size_are_refused():
    net = build_fcn8s(3, 2, gen(), **TINY).eval()
    with pytest.raises(KeyError, match="conv6_1"):
        net(torch.zeros(1, 3, 32, 32), features=["conv6_1"])
    with pytest.raises(KeyError, match="fc7"):
        net.encode(torch.zeros(1, 3, 32, 32), "fc7")
    with pytest.raises(ValueError, match="multiple of 32"):
        net(torch.zeros(1, 3, 48, 64))


def test_untrained_net_predicts_uniform():
    # Score layers start at zero (as in FCN), so the first loss is exactly ln K.
    net = build_fcn8s(3, 5, gen(), **TINY).eval()
    with torch.no_grad():
        logits, _ = net(torch.randn(1, 3, 64, 64, generator=gen(2)))
    assert torch.count_nonzero(logits) == 0


def test_initialisation_comes_from_the_generator_only():
    global_state = torch.get_rng_state()
    a = build_fcn8s(4, 3, gen(7), **TINY).state_dict()
    b = build_fcn8s(4, 3, gen(7), **TINY).state_dict()
    c = build_fcn8s(4, 3, gen(8), **TINY).state_dict()
    assert torch.equal(torch.get_rng_state(), global_state)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["stages.conv1_1.conv.weight"], c["stages.conv1_1.conv.weight"])
    assert all(torch.isfinite(v.float()).all() for v in a.values())


def test_batch_norm_off_gives_biases_and_no_norm():
    net = build_fcn8s(3, 2, gen(), batch_norm=False, **TINY)
    assert net.stages["conv1_1"].conv.bias is not None
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())


def test_bilinear_kernel_of_factor_two():
    # FCN's upsample_filt(4): taps 1/4, 3/4, 3/4, 1/4.
    k = bilinear_kernel(2, 4)
    taps = torch.tensor([0.25, 0.75, 0.75, 0.25])
    assert torch.allclose(k[0, 0], taps[:, None] * taps[None, :])
    assert torch.equal(k[0, 1], torch.zeros(4, 4))


@pytest.mark.parametrize("factor", [2, 8])
def test_learned_upsampling_starts_as_bilinear_interpolation(factor):
    net = build_fcn8s(3, 3, gen(), **TINY)
    up = net.up2_fr if factor == 2 else net.up8
    x = torch.randn(1, 3, 6, 6, generator=gen(4))
    with torch.no_grad():
        learned = up(x)
        fixed = F.interpolate(x, scale_factor=factor, mode="bilinear", align_corners=False)
    assert learned.shape == fixed.shape
    # They differ only where the transposed convolution sees the zero border.
    inner = slice(factor, -factor)
    assert torch.allclose(learned[..., inner, inner], fixed[..., inner, inner], atol=1e-5)


def test_generator_dropout_is_seeded_and_scaled():
    drop = GeneratorDropout(0.5).train()
    x = torch.ones(1000)
    drop.generator = gen(5)
    a = drop(x)
    drop.generator = gen(5)
    assert torch.equal(a, drop(x))
    assert set(a.unique().tolist()) <= {0.0, 2.0}
    assert 0.4 < (a == 0).float().mean() < 0.6
    assert torch.equal(drop.eval()(x), x)
    drop.train().generator = None
    with pytest.raises(RuntimeError, match="generator"):
        drop(x)


def test_empty_network_loads_a_state_dict():
    src = build_fcn8s(3, 2, gen(), **TINY)
    dst = empty_fcn8s(3, 2, **TINY)
    dst.load_state_dict(src.state_dict())
    x = torch.randn(1, 3, 32, 32, generator=gen(6))
    with torch.no_grad():
        assert torch.equal(src.eval()(x)[0], dst.eval()(x)[0])
