"""Batched, on-device image augmentations for BYOL pretraining and behaviour cloning.

The paper uses "the same set of data augmentations: random crops, colour jitter,
small rotations" in every experiment. ``augment`` does all of them on a whole
uint8 batch on the training device (CPU or CUDA): crop, rotation and flip are one
``affine_grid`` + ``grid_sample`` with per-sample parameters, then per-sample
colour jitter, then ImageNet normalisation. It also returns ``M``, the 2x2 map of
image content, so behaviour cloning can turn its action labels with the pictures
(``transform_actions``). ``center_view`` is the matching deterministic eval view.

    g = torch.Generator(device).manual_seed(0)
    x, M = augment(images, 112, AugmentConfig(), g)    # (B,3,112,112), (B,2,2)
    actions = transform_actions(actions, M)             # (B,3)

Randomness: every call draws exactly ``DRAWS`` uniforms per sample from
``generator`` whatever the config (unused draws are thrown away), so the stream
position after a call depends only on the batch size: runs are reproducible and
resumable from a saved ``generator.get_state()``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = ["DRAWS", "IMAGENET_MEAN", "IMAGENET_STD", "AugmentConfig", "augment", "center_view", "denormalise",
           "normalise", "transform_actions"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DRAWS = 9  # uniforms per sample per call: scale, shift x, shift y, angle, flip, brightness, contrast, saturation, hue
_LUMA = (0.299, 0.587, 0.114)  # Rec. 601, the Y row of YIQ: grey for contrast/saturation, kept by the hue rotation
_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=torch.float64)
_RGB_FROM_YIQ = torch.linalg.inv(_YIQ)  # once here, in float64: exact enough that grey stays grey


@dataclass(frozen=True)
class AugmentConfig:
    """Strengths of the augmentations; the defaults are the pretraining set.

    * ``crop_scale``: the crop is a square whose side is a fraction, uniform in this
      range, of the side of the largest centred square (``min(H, W)``).
    * ``max_shift``: the crop centre moves uniformly within this fraction of the free
      margin, i.e. of how far it can move with the (rotated) crop still inside the
      image; 0 keeps it centred.
    * ``rotation_deg``: the content turns by an angle uniform in [-r, r].
    * ``brightness``, ``contrast``, ``saturation``: as torchvision's ColorJitter, a
      factor uniform in [1 - b, 1 + b]; applied in that fixed order, then ``hue``.
    * ``hue``: a shift uniform in [-h, h] turns of the colour wheel, done as a
      rotation of the chroma plane in YIQ (close to HSV hue, and cheap); 0 disables.
    * ``flip``: mirror left-right with probability 0.5.

    Everything off (``crop_scale=(1, 1), max_shift=0, rotation_deg=0``, jitter 0,
    no flip) gives ``center_view``.
    """

    crop_scale: tuple[float, float] = (0.6, 1.0)
    max_shift: float = 1.0
    rotation_deg: float = 10.0
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.0
    flip: bool = False

    def __post_init__(self) -> None:
        scale = tuple(float(s) for s in self.crop_scale)
        object.__setattr__(self, "crop_scale", scale)
        if len(scale) != 2 or not (0 < scale[0] <= scale[1] <= 1):
            raise ValueError(f"crop_scale must be (lo, hi) with 0 < lo <= hi <= 1, got {self.crop_scale}")
        ranges = {"max_shift": 1.0, "rotation_deg": 180.0, "brightness": 1.0, "contrast": 1.0,
                  "saturation": 1.0, "hue": 0.5}
        for name, top in ranges.items():
            value = getattr(self, name)
            if not (0 <= value <= top):  # also rejects NaN
                raise ValueError(f"{name} must be in [0, {top:g}], got {value}")
        if not isinstance(self.flip, bool):
            raise TypeError(f"flip must be True or False, got {self.flip!r}")


def normalise(x01: torch.Tensor) -> torch.Tensor:
    """(B,3,h,w) float in [0, 1] -> ImageNet-normalised (a new tensor)."""
    return (x01 - x01.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)).div_(x01.new_tensor(IMAGENET_STD).view(1, 3, 1, 1))


def denormalise(x: torch.Tensor) -> torch.Tensor:
    """Inverse of ``normalise`` (for looking at the views): (B,3,h,w) -> [0, 1]."""
    return x * x.new_tensor(IMAGENET_STD).view(1, 3, 1, 1) + x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)


def _float32(fn):
    """Run fn with autocast off on its first argument's device: the training step calls augment
    inside autocast, and bf16 matmuls would make the grid (~0.5 px off), colours and actions bf16."""
    @functools.wraps(fn)
    def wrapper(first: torch.Tensor, *args, **kwargs):
        with torch.autocast(first.device.type, enabled=False):
            return fn(first, *args, **kwargs)
    return wrapper


def _as_float(images: torch.Tensor, size: int) -> torch.Tensor:
    """Checked uint8 (B,3,H,W), any strides -> float32 0..255, the one conversion of the batch."""
    if images.dtype != torch.uint8 or images.dim() != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be uint8 (B, 3, H, W), got {images.dtype} {tuple(images.shape)}")
    if not isinstance(size, int) or size < 1:
        raise ValueError(f"size must be a positive int, got {size!r}")
    return images.float()  # keeps channels_last; grid_sample reads either layout


def _sample(x: torch.Tensor, half: torch.Tensor, A: torch.Tensor, t: torch.Tensor, size: int) -> torch.Tensor:
    """Resample (B,3,H,W) -> (B,3,size,size): output q in [-1,1]^2 reads input pixel p = half * A q + t.

    p, t are in pixels from the image centre, x right, y down, so A acts isotropically;
    affine_grid wants input coordinates normalised per axis (g = p / (W/2, H/2)), hence
    each row of theta is divided by its own half-dimension.
    """
    b, _, h, w = x.shape
    inv = x.new_tensor([2.0 / w, 2.0 / h])                                      # (2,)
    theta = torch.cat([A * (half[:, None, None] * inv[None, :, None]), (t * inv)[:, :, None]], dim=2)  # (B,2,3)
    grid = F.affine_grid(theta, [b, 3, size, size], align_corners=False)        # (B,S,S,2)
    # Reflection, not zeros: a rotated full-height crop pokes past the image, and black
    # corner wedges would be a trivial cue to the angle (and off the image statistics).
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False).contiguous()


def _geometry(u: torch.Tensor, h: int, w: int, cfg: AugmentConfig):
    """u (B,5) uniforms -> half-side (B,) px, sampler map A (B,2,2), shift t (B,2) px, content map M (B,2,2)."""
    lo, hi = cfg.crop_scale
    half = (lo + (hi - lo) * u[:, 0]) * (min(h, w) / 2)                        # (B,)
    angle = math.radians(cfg.rotation_deg) * (2 * u[:, 3] - 1)                  # (B,)
    cos, sin = angle.cos(), angle.sin()
    flip = torch.where((u[:, 4] < 0.5) & cfg.flip, -1.0, 1.0)                   # (B,)
    # M = diag(flip, 1) @ R(angle): content turned by angle (x towards y: clockwise on
    # screen, as y points down), then mirrored. The sampler needs the inverse, M^T.
    M = torch.stack([torch.stack([flip * cos, -flip * sin], -1), torch.stack([sin, cos], -1)], -2)
    # The rotated square's bounding box has half-size half * (|cos| + |sin|); the centre
    # may move as far as that box still fits, so crops do not leave the image needlessly.
    margin = (u.new_tensor([w / 2, h / 2]) - (half * (cos.abs() + sin.abs()))[:, None]).clamp(min=0)  # (B,2)
    t = cfg.max_shift * margin * (2 * u[:, 1:3] - 1)                            # (B,2)
    return half, M.transpose(1, 2), t, M


def _jitter(x: torch.Tensor, u: torch.Tensor, cfg: AugmentConfig) -> torch.Tensor:
    """(B,3,S,S) float 0..255 -> colour-jittered in [0, 1]; u (B,4) uniforms. Clamps after each step, as torchvision."""
    def factor(k: int, strength: float) -> torch.Tensor:                       # (B,1,1,1) in [1-s, 1+s]
        return (1 + strength * (2 * u[:, k] - 1)).view(-1, 1, 1, 1)

    luma = x.new_tensor(_LUMA)                                                 # (3,)
    x = x.mul_(factor(0, cfg.brightness) / 255)                                # /255 folded in: one pass
    if cfg.brightness:
        x.clamp_(0, 1)
    # Blends x <- f x + (1 - f) grey in place (addcmul: one pass): the batch is big and
    # memory-bound on CPU. Grey via matmul: einsum/conv over channels are 10-30x slower there.
    if cfg.contrast:
        c = factor(1, cfg.contrast)
        mean = (x.mean((2, 3)) @ luma).view(-1, 1, 1, 1)                       # (B,1,1,1) mean grey
        torch.addcmul(mean * (1 - c), x, c, out=x).clamp_(0, 1)
    if cfg.saturation:
        s = factor(2, cfg.saturation)
        grey = (luma @ x.flatten(2)).view(x.shape[0], 1, *x.shape[2:])         # (B,1,S,S)
        torch.addcmul(grey.mul_(1 - s), x, s, out=x).clamp_(0, 1)
    if cfg.hue:
        turn = 2 * math.pi * cfg.hue * (2 * u[:, 3] - 1)                       # (B,) radians
        cos, sin, one, zero = turn.cos(), turn.sin(), torch.ones_like(turn), torch.zeros_like(turn)
        rot = torch.stack([one, zero, zero, zero, cos, -sin, zero, sin, cos], -1).view(-1, 3, 3)  # turns I,Q
        mix = _RGB_FROM_YIQ.to(x) @ rot @ _YIQ.to(x)                           # (B,3,3) acting on RGB
        x = torch.einsum("bij,bjhw->bihw", mix, x).clamp_(0, 1)
    return x


@_float32
def augment(images: torch.Tensor, size: int, config: AugmentConfig,
            generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 (B,3,H,W) RGB -> (x float32 (B,3,size,size) ImageNet-normalised, M float32 (B,2,2)).

    One random view per image: square crop, rotation, optional flip, colour jitter.
    ``M`` maps directions in the input picture (pixels, x right, y down) to where they
    point in the view; feed it to ``transform_actions``. Draws ``DRAWS`` uniforms per
    sample from ``generator`` (on its own device), whatever ``config`` enables.
    """
    x = _as_float(images, size)
    b, _, h, w = x.shape
    u = torch.rand(b, DRAWS, generator=generator, device=generator.device).to(x.device)  # (B,9)
    half, A, t, M = _geometry(u[:, :5], h, w, config)
    x = _jitter(_sample(x, half, A, t, size), u[:, 5:], config)
    return normalise(x), M


@_float32
def center_view(images: torch.Tensor, size: int) -> torch.Tensor:
    """Deterministic eval view: the largest centred square, resized to size, float32 normalised (B,3,size,size).

    Same sampler as ``augment`` (bilinear, no antialiasing), so eval sees the pixels
    of a training view with every augmentation off.
    """
    x = _as_float(images, size)
    b, _, h, w = x.shape
    half = x.new_full((b,), min(h, w) / 2)
    eye = torch.eye(2, dtype=x.dtype, device=x.device).expand(b, 2, 2)
    x = _sample(x, half, eye, x.new_zeros(b, 2), size)
    return normalise(x.mul_(1 / 255))


@_float32
def transform_actions(actions: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    """(B,3) camera-frame actions (x right, y down, z forward) -> those matching the augmented views.

    xy' = M @ xy, z unchanged. Why: a translation (x, y, z) makes the scene expand
    from its focus of expansion at pixel f (x, y) / z from the principal point. The
    view shows the picture turned/mirrored by M about its centre, which moves that
    point to f M (x, y) / z: the action (M (x, y), z) seen by an unaugmented camera.
    Crop scale is a focal-length change and leaves directions alone; the crop shift
    moves the principal point, which is ignored (approximation: the crop centre is
    taken as the principal point). Rotation deltas (pseudo-vectors) are not handled.
    """
    if actions.dim() != 2 or actions.shape[1] != 3 or M.shape != (actions.shape[0], 2, 2):
        raise ValueError(f"actions must be (B, 3) and M (B, 2, 2), got {tuple(actions.shape)} and {tuple(M.shape)}")
    xy = torch.einsum("bij,bj->bi", M.to(actions), actions[:, :2])             # (B,2) in the actions' dtype
    return torch.cat([xy, actions[:, 2:]], dim=1)
