"""Pretrained VGG-16 / VGG-16-BN weights from a file, and frozen encoders with their cache.

The state dicts are written here in torchvision's exact layout, built by hand
(torchvision is not a dependency): ``features.N`` at the convolution indices
of ``vgg16`` and ``vgg16_bn``, the batch norm of ``vgg16_bn`` at ``N + 1``.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from pydantic import ValidationError
from support_segmenters import textured_cells

from novelmap.errors import UserError
from novelmap_segmenter_fcn.network import (
    CONV_NAMES,
    STAGE_NAMES,
    build_fcn8s,
    empty_fcn8s,
    freeze_boundary,
)
from novelmap_segmenter_fcn.params import FCNParams
from novelmap_segmenter_fcn.pretrained import (
    VGG16_BN_CONV_INDICES,
    VGG16_CONV_INDICES,
    load_into,
    map_encoder,
    read_state_dict,
)
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

torch.set_num_threads(1)
IGNORE = 255
#: VGG-16's 13 convolutions: (in, out) channels, conv1_1 .. conv5_3.
VGG16_CONVS = [
    (3, 64), (64, 64),
    (64, 128), (128, 128),
    (128, 256), (256, 256), (256, 256),
    (256, 512), (512, 512), (512, 512),
    (512, 512), (512, 512), (512, 512),
]  # fmt: skip
#: After which convolution (0-based) torchvision's features has a max-pool.
POOL_AFTER = {1, 3, 6, 9, 12}


def test_the_index_tables_are_torchvisions():
    # vgg16 cfg "D": 64, 64, M, 128, 128, M, 256 x3, M, 512 x3, M, 512 x3, M; a conv
    # is followed by a ReLU (and, in vgg16_bn, a BatchNorm2d first), an M is one layer.
    def conv_indices(batch_norm: bool) -> list[int]:
        cfg = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M"]
        cfg += [512, 512, 512, "M"]
        out, i = [], 0
        for v in cfg:
            if v == "M":
                i += 1
            else:
                out.append(i)
                i += 3 if batch_norm else 2
        return out

    assert list(VGG16_CONV_INDICES) == conv_indices(False)
    assert list(VGG16_BN_CONV_INDICES) == conv_indices(True)
    assert VGG16_CONV_INDICES == (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
    assert VGG16_BN_CONV_INDICES == (0, 3, 7, 10, 14, 17, 20, 24, 27, 30, 34, 37, 40)


def vgg_state_dict(batch_norm: bool, seed: int = 0, classifier: bool = True) -> dict:
    """A VGG-16(-BN) state dict in torchvision's layout with random, well-scaled values."""
    g = torch.Generator().manual_seed(seed)
    indices = VGG16_BN_CONV_INDICES if batch_norm else VGG16_CONV_INDICES
    sd = {}
    for (cin, cout), i in zip(VGG16_CONVS, indices, strict=True):
        sd[f"features.{i}.weight"] = (
            torch.randn(cout, cin, 3, 3, generator=g) * (2 / (9 * cin)) ** 0.5
        )
        sd[f"features.{i}.bias"] = 0.1 * torch.randn(cout, generator=g)
        if batch_norm:
            sd[f"features.{i + 1}.weight"] = 1 + 0.1 * torch.randn(cout, generator=g)
            sd[f"features.{i + 1}.bias"] = 0.1 * torch.randn(cout, generator=g)
            sd[f"features.{i + 1}.running_mean"] = 0.2 * torch.randn(cout, generator=g)
            sd[f"features.{i + 1}.running_var"] = 0.5 + torch.rand(cout, generator=g)
            sd[f"features.{i + 1}.num_batches_tracked"] = torch.tensor(1000)
    if classifier:  # the small ones of VGG's classifier; they are ignored
        sd["classifier.0.bias"] = torch.zeros(4096)
        sd["classifier.6.weight"] = torch.zeros(1000, 4096)
        sd["classifier.6.bias"] = torch.zeros(1000)
    return sd


def reference_features(sd: dict, x: torch.Tensor, batch_norm: bool, first=None) -> torch.Tensor:
    """VGG-16's ``features`` (pool5) written out with torch.nn.functional, eval mode."""
    indices = VGG16_BN_CONV_INDICES if batch_norm else VGG16_CONV_INDICES
    for n, i in enumerate(indices):
        w = sd[f"features.{i}.weight"] if n or first is None else first
        x = F.conv2d(x, w, sd[f"features.{i}.bias"], padding=1)
        if batch_norm:
            x = F.batch_norm(
                x,
                sd[f"features.{i + 1}.running_mean"],
                sd[f"features.{i + 1}.running_var"],
                sd[f"features.{i + 1}.weight"],
                sd[f"features.{i + 1}.bias"],
                training=False,
                eps=1e-5,
            )
        x = F.relu(x)
        if n in POOL_AFTER:
            x = F.max_pool2d(x, 2, 2)
    return x


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Both layouts written with torch.save: VGG-16-BN (zip) and VGG-16 (torch's old format,
    which torchvision's own .pth files use)."""
    folder = tmp_path_factory.mktemp("vgg")
    plain, bn = vgg_state_dict(False, seed=1), vgg_state_dict(True, seed=2)
    torch.save(plain, folder / "vgg16.pth", _use_new_zipfile_serialization=False)
    torch.save(bn, folder / "vgg16_bn.pth")
    return {False: (str(folder / "vgg16.pth"), plain), True: (str(folder / "vgg16_bn.pth"), bn)}


def full_width_net(batch_norm: bool, bands: int = 3):
    return build_fcn8s(bands, 2, torch.Generator().manual_seed(0), width=1.0, batch_norm=batch_norm)


# -- mapping ------------------------------------------------------------------
@pytest.mark.parametrize("batch_norm", [False, True])
def test_the_encoder_gets_the_files_tensors_and_computes_vggs_features(files, batch_norm):
    path, sd = files[batch_norm]
    net = full_width_net(batch_norm)
    head_before = net.fc7.weight.clone()
    load_into(net, map_encoder(read_state_dict(path), net, path))
    indices = VGG16_BN_CONV_INDICES if batch_norm else VGG16_CONV_INDICES
    for layer, i in zip(CONV_NAMES, indices, strict=True):
        unit = net.stages[layer]
        assert torch.equal(unit.conv.weight, sd[f"features.{i}.weight"])
        if batch_norm:
            assert unit.conv.bias is None
            for name in ("weight", "bias", "running_var"):
                assert torch.equal(getattr(unit.norm, name), sd[f"features.{i + 1}.{name}"])
            # The conv bias is folded into the running mean.
            folded = sd[f"features.{i + 1}.running_mean"] - sd[f"features.{i}.bias"]
            assert torch.equal(unit.norm.running_mean, folded)
            assert int(unit.norm.num_batches_tracked) == 1000
        else:
            assert torch.equal(unit.conv.bias, sd[f"features.{i}.bias"])
    assert torch.equal(net.fc7.weight, head_before)  # the head is not touched
    x = torch.randn(2, 3, 32, 64, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        ours = net.eval().encode(x, "pool5")
        ref = reference_features(sd, x, batch_norm)
    assert ours.shape == ref.shape == (2, 512, 1, 2)
    torch.testing.assert_close(ours, ref, rtol=1e-4, atol=1e-4)
    assert ref.abs().max() > 0.1  # a real signal made it through 13 layers


@pytest.mark.parametrize("bands", [1, 2, 4, 6])
def test_other_band_counts_take_the_first_filters_or_the_rgb_mean(files, bands):
    path, sd = files[True]
    net = full_width_net(True, bands)
    load_into(net, map_encoder(read_state_dict(path), net, path))
    rgb = sd["features.0.weight"]
    w = net.stages["conv1_1"].conv.weight
    assert w.shape == (64, bands, 3, 3)
    assert torch.equal(w[:, : min(bands, 3)], rgb[:, : min(bands, 3)])
    for extra in range(3, bands):
        torch.testing.assert_close(w[:, extra], rgb.mean(dim=1), rtol=0, atol=1e-7)
    x = torch.randn(1, bands, 32, 32, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        ref = reference_features(sd, x, True, first=w)
        torch.testing.assert_close(net.eval().encode(x, "pool5"), ref, rtol=1e-4, atol=1e-4)


def test_fit_with_pretrained_and_frozen_encoder_keeps_the_files_weights(files):
    path, sd = files[True]
    images, labels = textured_cells(2, 32, np.random.default_rng(0))
    seg = FCNSegmenter(
        width=1.0, pretrained=path, freeze="encoder", max_steps=1, batch_size=2, val_fraction=0
    )
    seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    for layer, i in zip(CONV_NAMES, VGG16_BN_CONV_INDICES, strict=True):
        unit = seg.network_.stages[layer]
        assert torch.equal(unit.conv.weight, sd[f"features.{i}.weight"])
        assert torch.equal(unit.norm.running_var, sd[f"features.{i + 1}.running_var"])
    fresh = build_fcn8s(3, 2, torch.Generator().manual_seed(0), width=1.0)
    assert not torch.equal(seg.network_.score_fr.weight, fresh.score_fr.weight)  # the head trained
    # A second fit reuses the weights read the first time.
    kept = seg.pretrained_encoder_
    seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=1)
    assert seg.pretrained_encoder_ is kept


def test_fine_tuning_changes_the_encoder(files):
    path, sd = files[False]
    images, labels = textured_cells(2, 32, np.random.default_rng(0))
    seg = FCNSegmenter(
        width=1.0, batch_norm=False, pretrained=path, max_steps=1, batch_size=2, val_fraction=0
    )
    seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert not torch.equal(seg.network_.stages["conv5_3"].conv.weight, sd["features.28.weight"])


# -- refusals -----------------------------------------------------------------
def one_line(info) -> str:
    assert len(info.value.lines) == 1 and "\n" not in str(info.value)
    return str(info.value)


def test_every_mismatch_is_one_line_naming_the_key_and_both_shapes(files, tmp_path):
    path, sd = files[True]
    bad = dict(sd)
    bad["features.3.weight"] = torch.zeros(64, 32, 3, 3)
    bad["features.41.running_var"] = torch.zeros(7)
    del bad["features.38.bias"]
    bad["features.44.weight"] = torch.zeros(3)
    file = tmp_path / "bad.pth"
    torch.save(bad, file)
    net = full_width_net(True)
    with pytest.raises(UserError) as info:
        map_encoder(read_state_dict(str(file)), net, str(file))
    lines = info.value.lines
    assert all("\n" not in line and line.startswith(f"{file}: ") for line in lines)
    body = [line[len(f"{file}: ") :] for line in lines]
    assert body == [
        "features.3.weight is (64, 32, 3, 3), conv1_2 needs (64, 64, 3, 3)",
        "features.38.bias is missing, conv5_2 needs (512,)",
        "features.41.running_var is (7,), conv5_3 needs (512,)",
        "features.44.weight (3,) has no place in the fcn's encoder",
    ]


def test_a_wrong_band_count_in_the_file_is_named(files, tmp_path):
    _, sd = files[False]
    file = tmp_path / "gray.pth"
    torch.save({**sd, "features.0.weight": torch.zeros(64, 1, 3, 3)}, file)
    net = full_width_net(False)
    with pytest.raises(UserError) as info:
        map_encoder(read_state_dict(str(file)), net, str(file))
    assert one_line(info).endswith(
        "features.0.weight is (64, 1, 3, 3), conv1_1 needs (64, 3, 3, 3)"
    )


def test_many_mismatches_are_capped(tmp_path):
    file = tmp_path / "resnetish.pth"
    torch.save({f"features.{i}.conv.weight": torch.zeros(1) for i in range(100)}, file)
    net = full_width_net(False)
    with pytest.raises(UserError) as info:
        map_encoder(read_state_dict(str(file)), net, str(file))
    assert len(info.value.lines) == 20
    assert info.value.lines[-1].endswith("more mismatches")


@pytest.mark.parametrize("file_bn", [False, True])
def test_the_files_kind_must_match_batch_norm(files, file_bn):
    path, _ = files[file_bn]
    net = full_width_net(not file_bn)
    with pytest.raises(UserError) as info:
        map_encoder(read_state_dict(path), net, path)
    need = "true" if file_bn else "false"
    assert one_line(info).endswith(f"state dict; it needs the fcn's batch_norm: {need}")


class NotATensor:
    pass


@pytest.mark.parametrize(
    ("write", "reason"),
    [
        (lambda p: p.write_bytes(b""), "the file is empty"),
        (lambda p: p.write_bytes(b"hello, not torch"), "not a file torch.save wrote"),
        (lambda p: p.write_bytes(b"PK\x03\x04" + b"\0" * 50), "truncated or damaged zip archive"),
        (lambda p: torch.save([torch.zeros(2)], p), "it holds a list, not a dict"),
        (lambda p: torch.save(torch.zeros(2), p), "it holds a Tensor, not a dict"),
        (
            lambda p: torch.save({"x": NotATensor()}, p),
            "it holds Python objects other than tensors and plain values",
        ),
        (lambda p: p.write_bytes(pickle.dumps({"a": 1})), "not a file torch.save wrote"),
        (
            lambda p: torch.save({"features.0.weight": "conv"}, p),
            "entry 'features.0.weight' is a str, not a tensor",
        ),
        (lambda p: torch.save({"conv1.weight": torch.zeros(1)}, p), "no features.N keys; e.g."),
        (lambda p: torch.save({"state_dict": {}}, p), "entry 'state_dict' is a dict, not a tensor"),
    ],
)
def test_a_file_that_is_not_a_state_dict_is_one_line(tmp_path, write, reason):
    file = tmp_path / "weights.pth"
    write(file)
    with pytest.raises(UserError) as info:
        read_state_dict(str(file))
    message = one_line(info)
    assert message.startswith(f"{file}: not a VGG-16 state dict ("), message
    assert reason in message, message
    assert "weights_only" not in message
    exc = info.value
    assert exc.__cause__ is None and (exc.__context__ is None or exc.__suppress_context__)


def test_missing_files_and_directories(tmp_path):
    with pytest.raises(UserError, match="no such pretrained weights file"):
        read_state_dict(str(tmp_path / "none.pth"))
    with pytest.raises(UserError, match=r"not a VGG-16 state dict \(it is a directory\)"):
        read_state_dict(str(tmp_path))


def test_params_check_the_file_and_the_width(files, tmp_path):
    path, _ = files[True]
    assert FCNParams(pretrained=path, width=1.0).pretrained == path
    with pytest.raises(ValidationError, match="does not exist"):
        FCNParams(pretrained=str(tmp_path / "none.pth"), width=1.0)
    with pytest.raises(ValidationError, match="is a directory"):
        FCNParams(pretrained=str(tmp_path), width=1.0)
    with pytest.raises(ValidationError, match=r"need width 1\.0 .* got width 0\.125"):
        FCNParams(pretrained=path)
    with pytest.raises(UserError) as info:  # built in Python: checked as the config checks it
        FCNSegmenter(pretrained=path)
    assert one_line(info).startswith("FCNSegmenter: pretrained weights need width 1.0")
    seg = FCNSegmenter(pretrained=path, width=1.0)
    seg.width = 0.125  # set behind the parameter check's back: fit still refuses it
    images, labels = textured_cells(1, 32, np.random.default_rng(0))
    with pytest.raises(UserError) as info:
        seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert "need width 1.0" in one_line(info)


# -- freeze -------------------------------------------------------------------
def test_freeze_settings():
    assert freeze_boundary("none") is None
    assert freeze_boundary("encoder") == "pool5"
    assert freeze_boundary("up_to:conv3_3") == "pool3"  # the pool after it has no weights
    assert freeze_boundary("up_to:conv3_2") == "conv3_2"
    assert freeze_boundary("up_to:conv1_1") == "conv1_1"
    for bad in ("all", "up_to:fc7", "up_to:pool3", "up_to:", "encoder "):
        with pytest.raises(ValueError, match="expected 'none', 'encoder' or 'up_to:LAYER'"):
            freeze_boundary(bad)
        with pytest.raises(ValidationError, match="up_to:LAYER"):
            FCNParams(freeze=bad)
    with pytest.raises(UserError, match=r"^FCNSegmenter\.freeze: expected 'none', 'encoder'"):
        FCNSegmenter(freeze="all")
    seg = FCNSegmenter()
    seg.freeze = "all"  # set behind the parameter check's back: fit still refuses it
    images, labels = textured_cells(1, 32, np.random.default_rng(0))
    with pytest.raises(UserError, match="freeze: expected"):
        seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)


SMALL = {"width": 0.125, "epochs": 3, "batch_size": 2, "dropout": 0.2}


@pytest.fixture(scope="module")
def pool():
    return textured_cells(6, 32, np.random.default_rng(0))


def fit(images, labels, seed=0, seg=None, **params):
    seg = seg or FCNSegmenter(**{**SMALL, **params})
    return seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=seed)


def state_of(seg):
    return {k: v.clone() for k, v in seg.network_.state_dict().items()}


@pytest.mark.parametrize("freeze", ["encoder", "up_to:conv2_2", "up_to:conv3_1"])
def test_frozen_layers_do_not_change_and_the_rest_trains(pool, freeze):
    images, labels = pool
    seg = fit(images, labels, freeze=freeze, val_fraction=0.34)
    initial = build_fcn8s(3, 2, torch.Generator().manual_seed(0), **seg._architecture())
    initial = initial.state_dict()
    boundary = freeze_boundary(freeze)
    frozen = STAGE_NAMES[: STAGE_NAMES.index(boundary) + 1]
    after = state_of(seg)
    for key, value in after.items():
        stage = key.split(".")[1] if key.startswith("stages.") else None
        if stage in frozen:
            # Weights and batch-norm statistics alike: frozen batch norm is in eval mode.
            assert torch.equal(value, initial[key]), key
            assert not key.endswith("weight") or not seg.network_.get_parameter(key).requires_grad
        elif key.endswith(("conv.weight", "running_mean")) or key == "fc7.weight":
            assert not torch.equal(value, initial[key]), key
    optimizer = seg._make_optimizer(seg.network_)
    in_optimizer = {id(p) for group in optimizer.param_groups for p in group["params"]}
    for name, param in seg.network_.named_parameters():
        assert (id(param) in in_optimizer) == param.requires_grad, name


@pytest.mark.parametrize("augment", [False, True])
@pytest.mark.parametrize("freeze", ["encoder", "up_to:conv1_2"])
def test_the_cache_changes_nothing(pool, augment, freeze):
    images, labels = pool
    # warm_start: the retrain keeps the frozen weights (without pretrained weights a
    # fresh fit would draw a new random encoder from its seed).
    options = {"freeze": freeze, "augment": augment, "val_fraction": 0.34, "warm_start": True}
    cached = FCNSegmenter(**SMALL, **options, feature_cache_mb=64)
    uncached = FCNSegmenter(**SMALL, **options, feature_cache_mb=0)
    tiny = FCNSegmenter(**SMALL, **options, feature_cache_mb=1)  # fills up part-way
    for seed in (0, 1):  # a retrain: the cached one reuses the first fit's entries
        states = [state_of(fit(images, labels, seed, seg)) for seg in (cached, uncached, tiny)]
        for other in states[1:]:
            assert states[0].keys() == other.keys()
            assert all(torch.equal(states[0][k], other[k]) for k in states[0])
        assert uncached.feature_cache_info_["entries"] == 0
    info = cached.feature_cache_info_
    if augment:
        assert info["hits"] > 0 and info["entries"] <= 8 * len(images)
    else:  # every cell and the identity only: nothing left to compute in the second fit
        assert info["misses"] == 0 and info["entries"] == len(images)
    assert 0 < tiny.feature_cache_info_["mib"] <= 1
    np.testing.assert_array_equal(cached.predict_proba(images), uncached.predict_proba(images))


def test_the_cache_is_keyed_by_content_and_dropped_when_the_frozen_weights_change(pool):
    images, labels = pool
    seg = fit(images, labels, augment=False, freeze="encoder", val_fraction=0, warm_start=False)
    assert seg.feature_cache_info_["misses"] == len(images)
    order = np.array([3, 0, 5, 1, 4, 2])
    fit(images[order], labels[order], seed=0, seg=seg)  # same cells, another order
    assert seg.feature_cache_info_ == {**seg.feature_cache_info_, "hits": 3 * 6, "misses": 0}
    # Without pretrained weights another seed draws another (frozen) encoder.
    fit(images, labels, seed=5, seg=seg)
    assert seg.feature_cache_info_["misses"] == len(images)


def test_a_frozen_encoder_keeps_the_first_fits_band_statistics(pool):
    images, labels = pool
    seg = fit(images[:3], labels[:3], freeze="encoder", max_steps=1, warm_start=False)
    mean = seg.band_mean_.copy()
    fit(images[3:] * 0.5, labels[3:], seg=seg, seed=1)
    np.testing.assert_array_equal(seg.band_mean_, mean)
    free = fit(images[:3], labels[:3], max_steps=1, warm_start=False)
    fit(images[3:] * 0.5, labels[3:], seg=free, seed=1)
    assert not np.array_equal(free.band_mean_, mean)


def test_frozen_fit_checkpoint_round_trip(pool, tmp_path):
    images, labels = pool
    seg = fit(images, labels, freeze="up_to:conv2_2")
    seg.save(str(tmp_path / "m.pt"))
    back = FCNSegmenter(freeze="up_to:conv2_2").load(str(tmp_path / "m.pt"))
    np.testing.assert_array_equal(back.predict_proba(images), seg.predict_proba(images))


def test_empty_network_layout_matches_the_mapping_keys():
    # Every key map_encoder fills exists in the network, for both kinds.
    for batch_norm, sd in ((False, vgg_state_dict(False)), (True, vgg_state_dict(True))):
        net = empty_fcn8s(3, 2, width=1.0, batch_norm=batch_norm)
        mapped = map_encoder(sd, net, "mem")
        assert set(mapped) <= set(net.state_dict())
        assert {k for k in net.state_dict() if k.startswith("stages.")} == set(mapped)
