"""The five training objectives, one small module each, and the registry keyed by the ``--objective`` string.

Every objective is an ``nn.Module`` whose ``forward(batch, augment)`` takes a batch of
uint8 images on the training device and an ``augment`` callable ((B, 3, H, W) uint8
-> ((B, 3, S, S) float, (B, 2, 2) content map)) and returns ``(loss, metrics)``.

* ``temporal-byol`` (PLAY): BYOL where the second view is frame t + offset of the same
  recording rather than a second augmentation of frame t.
* ``instance-byol``: BYOL as published, two augmentations of one frame.
* ``ae`` / ``vae``: reconstruct a 64x64 copy of the augmented frame from the pooled
  encoder feature (the paper's generative baselines).
* ``bc``: behaviour cloning, the 3-D action from one frame (``encoder.Policy``).

Choices the paper leaves open, and what we took (all from BYOL or byol-pytorch unless
noted): projector and predictor are Linear-BN-ReLU-Linear with the paper's F384-F128
sizes; the target gets no predictor and no gradient; the loss is 2 - 2cos, summed over
both view orders; the EMA rate follows BYOL's cosine schedule from ``ema_base`` = 0.996
to 1. The VAE's latent has 128 dimensions and a Gaussian likelihood (MSE) with KL
scaled per pixel, so its reconstruction term matches the AE's. BC's loss is
MSE + ``direction_weight`` x (1 - cos) with weight 0.1 (the paper says "combined
direction and MSE loss" without the weight); steps whose true action is near zero have
no direction and are left out of the cosine term.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from playful.train.augment import transform_actions
from playful.train.encoder import AlexNetEncoder, Policy

__all__ = ["OBJECTIVES", "BYOL", "AutoEncoder", "BehaviourCloning", "Objective", "ema_rate", "get_objective"]

Augment = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
RECON = 64  # side of the AE/VAE reconstruction target
STILL = 1e-3  # a true BC action shorter than this (normalised units) has no direction


def channels_last(x: torch.Tensor) -> torch.Tensor:
    """Network input in NHWC strides: CPU max-pooling is ~8x faster there, and GPU convs prefer it."""
    return x.contiguous(memory_format=torch.channels_last)


def mlp(dim_in: int, hidden: int, dim_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim_in, hidden), nn.BatchNorm1d(hidden), nn.ReLU(inplace=True),
                         nn.Linear(hidden, dim_out))


def byol_loss(p: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Normalised L2 between prediction and target projection: 2 - 2 cos, per sample (B,)."""
    return 2 - 2 * F.cosine_similarity(p, z.detach(), dim=-1)


def ema_rate(step: int, steps: int, base: float) -> float:
    """BYOL's target decay: base at step 0, rising along a cosine to 1 at the last step."""
    return 1 - (1 - base) * (math.cos(math.pi * step / max(1, steps)) + 1) / 2


class BYOL(nn.Module):
    """Online encoder + projector + predictor against a momentum (EMA) target encoder + projector."""

    def __init__(self, layers: int = 3, *, temporal: bool = True, hidden: int = 384, dim: int = 128):
        super().__init__()
        self.temporal = temporal
        self.encoder = AlexNetEncoder(layers)
        self.projector = mlp(self.encoder.dim, hidden, dim)
        self.predictor = mlp(dim, hidden, dim)
        self.target_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.target_projector = copy.deepcopy(self.projector).requires_grad_(False)

    def forward(self, batch: dict, augment: Augment) -> tuple[torch.Tensor, dict]:
        other = batch["partner_image"] if self.temporal else batch["image"]
        (v1, _), (v2, _) = augment(batch["image"]), augment(other)  # frame t, and t + offset (or t again)
        views = channels_last(torch.cat([v1, v2]))  # one pass per network for both views: (2B, 3, S, S)
        p1, p2 = self.predictor(self.projector(self.encoder(views))).chunk(2)
        with torch.no_grad():
            z1, z2 = self.target_projector(self.target_encoder(views)).chunk(2)
        loss = (byol_loss(p1, z2) + byol_loss(p2, z1)).mean()
        return loss, {}

    @torch.no_grad()
    def reset_target(self) -> None:
        """The target networks become copies of the online ones (after the online encoder was initialised)."""
        self.target_encoder.load_state_dict(self.encoder.state_dict())
        self.target_projector.load_state_dict(self.projector.state_dict())

    @torch.no_grad()
    def update_target(self, tau: float) -> None:
        for online, target in ((self.encoder, self.target_encoder), (self.projector, self.target_projector)):
            for o, t in zip(online.parameters(), target.parameters()):
                t.lerp_(o.detach(), 1 - tau)
            for o, t in zip(online.buffers(), target.buffers()):
                t.copy_(o)  # BN statistics follow the online network


class AutoEncoder(nn.Module):
    """Encoder prefix -> pooled feature -> (VAE: Gaussian latent) -> deconvs -> 64x64 reconstruction."""

    def __init__(self, layers: int = 3, *, variational: bool = False, latent: int = 128):
        super().__init__()
        self.variational = variational
        self.encoder = AlexNetEncoder(layers)
        self.to_latent = nn.Linear(self.encoder.dim, 2 * latent if variational else latent)
        self.from_latent = nn.Linear(latent, 256 * 4 * 4)
        ups = []
        for c_in, c_out in ((256, 128), (128, 64), (64, 32)):  # 4 -> 8 -> 16 -> 32
            ups += [nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1), nn.ReLU(inplace=True)]
        self.decoder = nn.Sequential(*ups, nn.ConvTranspose2d(32, 3, 4, stride=2, padding=1))  # -> 64

    def forward(self, batch: dict, augment: Augment) -> tuple[torch.Tensor, dict]:
        x, _ = augment(batch["image"])
        x = channels_last(x)
        target = F.interpolate(x, size=(RECON, RECON), mode="area")  # (B, 3, 64, 64), normalised like x
        h = self.to_latent(self.encoder(x))
        kl = h.new_zeros(())
        if self.variational:
            mu, logvar = h.float().chunk(2, dim=-1)
            h = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
            kl = 0.5 * (mu.square() + logvar.exp() - 1 - logvar).sum(-1).mean() / target[0].numel()
        recon = self.decoder(self.from_latent(h).view(-1, 256, 4, 4))
        mse = F.mse_loss(recon.float(), target.float())
        return mse + kl, {"recon_mse": mse.detach(), **({"kl": kl.detach()} if self.variational else {})}


class BehaviourCloning(nn.Module):
    """Policy(frame) -> action; MSE + direction_weight x (1 - cos) against the (augmented) true action.

    The policy predicts in the training's action space: the stored actions, or with
    ``mean``/``std`` given, those standardised per component (kept as buffers, so
    policy.pt and ``play eval`` use the same space).
    """

    def __init__(self, *, direction_weight: float = 0.1, mean=None, std=None):
        super().__init__()
        self.direction_weight = direction_weight
        self.policy = Policy()
        self.register_buffer("action_mean", torch.as_tensor(mean if mean is not None else [0.0] * 3).float())
        self.register_buffer("action_std", torch.as_tensor(std if std is not None else [1.0] * 3).float())

    def targets(self, actions: torch.Tensor, content_map: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 3) stored actions -> training-space targets; a flip or roll of the frame turns the action with it."""
        if content_map is not None:
            actions = transform_actions(actions, content_map)
        return (actions.float() - self.action_mean) / self.action_std

    def forward(self, batch: dict, augment: Augment) -> tuple[torch.Tensor, dict]:
        x, content_map = augment(batch["image"])
        target = self.targets(batch["action"], content_map)
        pred = self.policy(channels_last(x)).float()
        mse = F.mse_loss(pred, target)
        moving = target.norm(dim=-1) > STILL
        cos = F.cosine_similarity(pred[moving], target[moving], dim=-1)
        direction = (1 - cos).mean() if moving.any() else pred.new_zeros(())
        return mse + self.direction_weight * direction, {"mse": mse.detach(), "direction": direction.detach()}


@dataclass(frozen=True)
class Objective:
    """An ``--objective`` choice: which reader view feeds it, how to build it, and its default step count."""

    name: str
    view: str  # "pairs" | "frames" | "actions" (playful.shards.readers)
    build: Callable[..., nn.Module]  # (TrainConfig, **objective-specific keywords) -> module
    default_steps: int
    pretraining: bool = True


OBJECTIVES: dict[str, Objective] = {o.name: o for o in (
    Objective("temporal-byol", "pairs", lambda c: BYOL(c.layers, temporal=True), 4500),
    Objective("instance-byol", "frames", lambda c: BYOL(c.layers, temporal=False), 4500),
    Objective("ae", "frames", lambda c: AutoEncoder(c.layers), 4500),
    Objective("vae", "frames", lambda c: AutoEncoder(c.layers, variational=True), 4500),
    Objective("bc", "actions", lambda c, **kw: BehaviourCloning(direction_weight=c.direction_weight, **kw), 1000,
              pretraining=False),
)}


def get_objective(name: str) -> Objective:
    if name not in OBJECTIVES:
        raise ValueError(f"unknown objective {name!r}; valid: {', '.join(OBJECTIVES)}")
    return OBJECTIVES[name]
