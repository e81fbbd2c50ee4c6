"""Batched augmentations: the geometry matches M, the eval view, determinism, colour jitter, config checks."""

from __future__ import annotations

import math

import pytest
import torch

from playful.train.augment import (
    DRAWS,
    IMAGENET_MEAN,
    IMAGENET_STD,
    AugmentConfig,
    augment,
    center_view,
    denormalise,
    transform_actions,
)

H, W = 120, 160  # non-square on purpose: affine_grid's normalised coordinates are anisotropic
OFF = AugmentConfig(crop_scale=(1, 1), max_shift=0, rotation_deg=0, brightness=0, contrast=0, saturation=0)


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def pixels(x: torch.Tensor) -> torch.Tensor:
    """Normalised views (B,3,S,S) -> 0..255 float."""
    return denormalise(x) * 255


def dot_image(b: int, row: int = 39, col: int = 100) -> tuple[torch.Tensor, torch.Tensor]:
    """(B,3,H,W) black with a white 3x3 dot centred on pixel (col, row); its centre in px from the image centre."""
    img = torch.zeros(b, 3, H, W, dtype=torch.uint8)
    img[:, :, row - 1:row + 2, col - 1:col + 2] = 255
    return img, torch.tensor([col + 0.5 - W / 2, row + 0.5 - H / 2])


def centroids(x: torch.Tensor) -> torch.Tensor:
    """Brightness centroids of views (B,3,S,S), in output px from the view centre, x right, y down -> (B,2)."""
    mass = pixels(x).mean(1).clamp(min=0)                                  # (B,S,S)
    s = mass.shape[-1]
    pos = torch.arange(s, dtype=torch.float32) + 0.5 - s / 2
    total = mass.sum((1, 2))
    return torch.stack([(mass.sum(1) * pos).sum(1) / total, (mass.sum(2) * pos).sum(1) / total], 1)


def test_shapes_dtypes_and_range():
    img = torch.randint(0, 256, (5, 3, H, W), dtype=torch.uint8)
    x, M = augment(img, 64, AugmentConfig(hue=0.2, flip=True), gen())
    assert x.shape == (5, 3, 64, 64) and x.dtype == torch.float32
    assert M.shape == (5, 2, 2) and M.dtype == torch.float32
    x01 = denormalise(x)
    assert torch.isfinite(x).all() and x01.min() >= -1e-5 and x01.max() <= 1 + 1e-5
    # M is a rotation, or a rotation times a mirror: orthogonal, det +-1
    assert torch.allclose(M @ M.transpose(1, 2), torch.eye(2).expand(5, 2, 2), atol=1e-6)
    assert torch.allclose(torch.linalg.det(M).abs(), torch.ones(5), atol=1e-6)


def test_autocast_does_not_change_the_views_or_actions():
    img = torch.randint(0, 256, (4, 3, H, W), dtype=torch.uint8)
    cfg = AugmentConfig(hue=0.1, flip=True)
    x, M = augment(img, 32, cfg, gen())
    a = transform_actions(torch.randn(4, 3, generator=gen()), M)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        xa, Ma = augment(img, 32, cfg, gen())
        aa = transform_actions(torch.randn(4, 3, generator=gen()), Ma)
        ca = center_view(img, 32)
    assert xa.dtype == ca.dtype == aa.dtype == torch.float32
    assert torch.equal(x, xa) and torch.equal(M, Ma) and torch.equal(a, aa)
    assert torch.equal(ca, center_view(img, 32))


def test_everything_off_is_the_center_view_for_any_strides():
    img = torch.randint(0, 256, (4, 3, H, W + 7), dtype=torch.uint8)
    odd = img[..., 7:].contiguous(memory_format=torch.channels_last)
    sliced = img[..., 7:]                                                          # non-contiguous
    ref = center_view(img[..., 7:].contiguous(), 48)
    for view in (odd, sliced):
        x, M = augment(view, 48, OFF, gen())
        assert torch.allclose(x, ref, atol=1e-5)
        assert torch.equal(M, torch.eye(2).expand(4, 2, 2))
        assert torch.allclose(center_view(view, 48), ref, atol=1e-5)


def test_center_view_of_a_constant_colour_is_the_normalised_constant():
    colour = torch.tensor([10, 128, 250], dtype=torch.uint8)
    img = colour.view(1, 3, 1, 1).expand(2, 3, H, W)
    x = center_view(img, 32)
    want = (colour.float() / 255 - torch.tensor(IMAGENET_MEAN)) / torch.tensor(IMAGENET_STD)
    assert torch.allclose(x, want.view(1, 3, 1, 1).expand_as(x), atol=1e-6)


def test_center_view_is_the_centred_square_left_stays_left():
    img = torch.zeros(1, 3, H, W, dtype=torch.uint8)
    img[:, 0, :, : W // 2] = 255     # left half red
    img[:, 2, :, W // 2:] = 255      # right half blue
    img[:, 1, :, :20] = 255          # a green band left of the centred square (cols 20..140)
    p = pixels(center_view(img, 30))[0]                                    # (3,30,30)
    assert (p[0, :, :14] > 254).all() and (p[2, :, :14] < 1).all()
    assert (p[2, :, 16:] > 254).all() and (p[0, :, 16:] < 1).all()
    assert p[1].max() < 1


def test_same_seed_same_views_other_seed_other_views():
    img = torch.randint(0, 256, (6, 3, H, W), dtype=torch.uint8)
    cfg = AugmentConfig(hue=0.1, flip=True)
    x1, m1 = augment(img, 40, cfg, gen(3))
    x2, m2 = augment(img, 40, cfg, gen(3))
    x3, m3 = augment(img, 40, cfg, gen(4))
    assert torch.equal(x1, x2) and torch.equal(m1, m2)
    assert not torch.allclose(x1, x3) and not torch.allclose(m1, m3)


def test_a_call_draws_a_fixed_number_per_sample_whatever_the_config():
    img = torch.randint(0, 256, (6, 3, H, W), dtype=torch.uint8)
    g1, g2, g3 = gen(5), gen(5), gen(5)
    augment(img, 16, OFF, g1)
    augment(img, 32, AugmentConfig(hue=0.3, flip=True), g2)
    torch.rand(6, DRAWS, generator=g3)
    assert torch.equal(g1.get_state(), g2.get_state()) and torch.equal(g1.get_state(), g3.get_state())


def test_flip_moves_a_left_marker_right_and_negates_x_actions():
    img = torch.zeros(16, 3, H, W, dtype=torch.uint8)
    img[:, :, 50:70, 30:50] = 255                                          # left of centre (cols 20..140 kept)
    x, M = augment(img, 60, AugmentConfig(**{**OFF.__dict__, "flip": True}), gen(1))
    flipped = M[:, 0, 0] < 0
    assert 0 < flipped.sum() < 16                                          # p = 0.5: both happen
    assert torch.equal(M[flipped], torch.diag(torch.tensor([-1.0, 1.0])).expand(int(flipped.sum()), 2, 2))
    p = pixels(x).mean(1)                                                  # (B,60,60)
    left, right = p[:, :, :30].mean((1, 2)), p[:, :, 30:].mean((1, 2))
    assert (right[flipped] > left[flipped] + 10).all() and (left[~flipped] > right[~flipped] + 10).all()
    actions = torch.tensor([[0.3, -0.2, 0.9]]).expand(16, 3)
    out = transform_actions(actions, M)
    sign = torch.where(flipped, -1.0, 1.0)
    assert torch.allclose(out, torch.stack([0.3 * sign, torch.full((16,), -0.2), torch.full((16,), 0.9)], 1))


@pytest.mark.parametrize("size", [120, 96])
@pytest.mark.parametrize("flip", [False, True])
def test_rotation_moves_content_by_M_in_true_pixels(size, flip):
    img, p = dot_image(12)
    cfg = AugmentConfig(**{**OFF.__dict__, "rotation_deg": 30.0, "flip": flip})
    x, M = augment(img, size, cfg, gen(2))
    angles = torch.atan2(M[:, 1, 0], M[:, 1, 1])                           # the row (sin, cos) holds the angle
    assert angles.max() - angles.min() > math.radians(20)                  # really several angles
    want = (M @ p) * (size / H)                                            # crop side is H px -> size px
    assert (centroids(x) - want).norm(dim=1).max() < 1.5


def test_transform_actions_identity_and_quarter_turn():
    a = torch.tensor([[1.0, 0.0, 2.0], [0.5, -0.25, 1.0]], dtype=torch.float64)
    assert torch.equal(transform_actions(a, torch.eye(2).expand(2, 2, 2)), a)
    quarter = torch.tensor([[0.0, -1.0], [1.0, 0.0]]).expand(2, 2, 2)   # R(+90°): x right -> y down
    out = transform_actions(a, quarter)
    assert out.dtype == torch.float64
    assert torch.allclose(out, torch.tensor([[0.0, 1.0, 2.0], [0.25, 0.5, 1.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="actions must be"):
        transform_actions(a[:, :2], quarter)


def test_half_crop_zooms_content_twice():
    img, p = dot_image(4)
    x, M = augment(img, H, AugmentConfig(**{**OFF.__dict__, "crop_scale": (0.5, 0.5)}), gen())
    assert torch.equal(M, torch.eye(2).expand(4, 2, 2))
    assert (centroids(x) - 2 * p).norm(dim=1).max() < 1.0


def test_shifted_rotated_crops_stay_inside_the_image():
    # Bilinear sampling of a linear ramp is exactly linear unless padding (a reflected fold) is read.
    rows, cols = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    img = torch.stack([cols, rows, rows], 0).to(torch.uint8).expand(32, 3, H, W)
    cfg = AugmentConfig(**{**OFF.__dict__, "crop_scale": (0.5, 0.5), "rotation_deg": 10.0, "max_shift": 1.0})
    x = pixels(augment(img, 32, cfg, gen(7))[0])                          # (32,3,32,32)
    q = torch.arange(32, dtype=torch.float32) + 0.5 - 16
    qy, qx = torch.meshgrid(q, q, indexing="ij")
    design = torch.stack([torch.ones(32 * 32), qx.flatten(), qy.flatten()], 1)   # (1024,3)
    for ch in (0, 1):
        values = x[:, ch].reshape(32, -1).T                                # (1024,B)
        fit = torch.linalg.lstsq(design, values).solution                  # (3,B)
        assert (design @ fit - values).abs().max() < 0.05
        centre = fit[0] - (W if ch == 0 else H) / 2 + 0.5                 # crop centre, px from the image centre
        assert centre.max() - centre.min() > 10                            # the centre does move


def test_brightness_scales_a_grey_image_within_the_factor_range():
    img = torch.full((64, 3, H, W), 128, dtype=torch.uint8)
    x, _ = augment(img, 16, AugmentConfig(**{**OFF.__dict__, "brightness": 0.4}), gen())
    p = pixels(x)
    per = p.flatten(1)
    assert (per.max(1).values - per.min(1).values < 1e-3).all()            # one factor per image
    factor = per[:, 0] / 128
    assert factor.min() >= 0.6 - 1e-4 and factor.max() <= 1.4 + 1e-4
    assert factor.min() < 0.8 and factor.max() > 1.2                       # it really jitters


def test_colour_jitter_keeps_a_grey_image_grey():
    grey = torch.randint(0, 256, (8, 1, H, W), dtype=torch.uint8).expand(8, 3, H, W)
    cfg = AugmentConfig(**{**OFF.__dict__, "contrast": 0.4, "saturation": 0.4, "hue": 0.5})
    p = pixels(augment(grey, 24, cfg, gen())[0])
    assert (p - p.mean(1, keepdim=True)).abs().max() < 1e-2


@pytest.mark.parametrize("field", ["saturation", "hue", "contrast"])
def test_saturation_hue_keep_luma_contrast_keeps_mean_grey(field):
    # Mid-range colours so that no clamping happens
    img = torch.randint(100, 151, (8, 3, H, W), dtype=torch.uint8)
    strength = 0.5 if field == "hue" else 0.4
    x, _ = augment(img, 24, AugmentConfig(**{**OFF.__dict__, field: strength}), gen())
    p, ref = pixels(x), pixels(center_view(img, 24))
    luma = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    y, y_ref = (p * luma).sum(1), (ref * luma).sum(1)                       # (B,24,24)
    if field == "contrast":
        assert torch.allclose(y.mean((1, 2)), y_ref.mean((1, 2)), atol=1e-2)
    else:
        assert torch.allclose(y, y_ref, atol=1e-2)
    assert (p - ref).abs().max() > 5                                         # it did change the colours


@pytest.mark.parametrize(("field", "value"), [
    ("crop_scale", (0.0, 1.0)), ("crop_scale", (0.8, 0.5)), ("crop_scale", (0.5, 1.2)), ("crop_scale", (1.0,)),
    ("max_shift", -0.1), ("max_shift", 1.5), ("rotation_deg", -1.0), ("rotation_deg", 181.0),
    ("brightness", 1.5), ("contrast", -0.1), ("saturation", float("nan")), ("hue", 0.6),
])
def test_bad_config_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AugmentConfig(**{field: value})


def test_bad_inputs_are_refused():
    with pytest.raises(TypeError, match="flip"):
        AugmentConfig(flip="yes")
    with pytest.raises(ValueError, match="uint8"):
        augment(torch.zeros(1, 3, 8, 8), 4, OFF, gen())
    with pytest.raises(ValueError, match="uint8"):
        center_view(torch.zeros(1, 1, 8, 8, dtype=torch.uint8), 4)
    with pytest.raises(ValueError, match="size"):
        center_view(torch.zeros(1, 3, 8, 8, dtype=torch.uint8), 0)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_runs_on_cuda_with_a_cuda_generator():
    img = torch.randint(0, 256, (8, 3, H, W), dtype=torch.uint8)
    cuda = img.cuda().contiguous(memory_format=torch.channels_last)
    g1, g2 = torch.Generator("cuda").manual_seed(0), torch.Generator("cuda").manual_seed(0)
    (x1, m1), (x2, m2) = augment(cuda, 32, AugmentConfig(hue=0.1, flip=True), g1), \
        augment(cuda, 32, AugmentConfig(hue=0.1, flip=True), g2)
    assert x1.is_cuda and m1.is_cuda and torch.equal(x1, x2) and torch.equal(m1, m2)
    assert transform_actions(torch.ones(8, 3, device="cuda"), m1).is_cuda
    assert torch.allclose(center_view(cuda, 32).cpu(), center_view(img, 32), atol=1e-4)
