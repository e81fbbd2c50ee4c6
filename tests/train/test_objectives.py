"""The objectives on their own: losses, the EMA target, gradients, and the registry."""

from __future__ import annotations

import math

import pytest
import torch

from playful.train.objectives import (BYOL, OBJECTIVES, AutoEncoder, BehaviourCloning, byol_loss, ema_rate,
                                      get_objective)


def identity_views(images):
    """Augmentation stand-in: float images as they are, the identity content map."""
    x = images.float() / 255
    return x, torch.eye(2).expand(len(x), 2, 2)


def frames(n=4, size=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, 3, size, size), generator=g, dtype=torch.uint8)


def test_byol_loss_is_normalised_l2():
    p = torch.tensor([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    z = torch.tensor([[3.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    expected = torch.tensor([0.0, 4.0, 2 - 2 * math.cos(math.pi / 4)])
    assert torch.allclose(byol_loss(p, z), expected, atol=1e-6)
    # equals the squared distance of the unit vectors
    pn, zn = p / p.norm(dim=1, keepdim=True), z / z.norm(dim=1, keepdim=True)
    assert torch.allclose(byol_loss(p, z), (pn - zn).square().sum(1), atol=1e-6)


def test_ema_rate_follows_byol_cosine_schedule():
    assert ema_rate(0, 100, 0.996) == pytest.approx(0.996)
    assert ema_rate(50, 100, 0.996) == pytest.approx(0.998)
    assert ema_rate(100, 100, 0.996) == pytest.approx(1.0)


def test_temporal_byol_uses_the_partner_frame_and_instance_byol_does_not():
    torch.manual_seed(0)
    temporal = BYOL(3, temporal=True).eval()  # eval: BN uses running stats, so losses compare directly
    instance = BYOL(3, temporal=False).eval()
    instance.load_state_dict(temporal.state_dict())
    batch = {"image": frames(seed=1), "partner_image": frames(seed=2)}
    same = {"image": batch["image"], "partner_image": batch["image"]}
    with torch.no_grad():
        t_loss, i_loss = temporal(batch, identity_views)[0], instance(batch, identity_views)[0]
        t_same = temporal(same, identity_views)[0]
    assert torch.allclose(i_loss, t_same)  # instance ignores partner_image
    assert not torch.allclose(t_loss, t_same)


def test_byol_gradients_reach_online_networks_only():
    torch.manual_seed(0)
    model = BYOL(3)
    loss, _ = model({"image": frames(), "partner_image": frames(seed=3)}, identity_views)
    loss.backward()
    assert all(p.grad is not None for p in model.encoder.parameters())
    assert all(p.grad is not None for p in model.predictor.parameters())
    assert all(not p.requires_grad and p.grad is None for p in model.target_encoder.parameters())


def test_update_target_moves_target_towards_online_by_one_minus_tau():
    torch.manual_seed(0)
    model = BYOL(3)
    with torch.no_grad():
        for p in model.encoder.parameters():
            p.add_(1.0)
    online, target = model.encoder.features[0].weight, model.target_encoder.features[0].weight
    before = target.clone()
    model.update_target(0.9)
    assert torch.allclose(target, 0.9 * before + 0.1 * online)
    model.update_target(1.0)  # tau 1: frozen
    assert torch.allclose(target, 0.9 * before + 0.1 * online)


@pytest.mark.slow
@pytest.mark.parametrize("variational", [False, True])
def test_autoencoders_reconstruct_64px_and_train(variational):
    torch.manual_seed(0)
    model = AutoEncoder(3, variational=variational)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batch = {"image": frames(n=8, size=64)}
    first = None
    for _ in range(8):
        loss, metrics = model(batch, identity_views)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else metrics["recon_mse"].item()
    assert metrics["recon_mse"].item() < first  # it learns to reconstruct the batch
    assert ("kl" in metrics) == variational


def test_bc_loss_is_mse_plus_weighted_direction():
    model = BehaviourCloning(direction_weight=0.5)
    batch = {"image": frames(n=3), "action": torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 1.0]])}
    with torch.no_grad():
        pred = model.policy(identity_views(batch["image"])[0])
        loss, metrics = model(batch, identity_views)
    mse = (pred - batch["action"]).square().mean()
    # the still step has no direction
    cos = torch.nn.functional.cosine_similarity(pred[[0, 2]], batch["action"][[0, 2]])
    assert torch.allclose(metrics["mse"], mse, atol=1e-6)
    assert torch.allclose(loss, mse + 0.5 * (1 - cos).mean(), atol=1e-6)


def test_bc_targets_follow_the_content_map_and_standardisation():
    model = BehaviourCloning(mean=[1.0, 0.0, 0.0], std=[2.0, 1.0, 4.0])
    actions = torch.tensor([[3.0, 1.0, 4.0]])
    flip = torch.tensor([[[-1.0, 0.0], [0.0, 1.0]]])
    assert torch.allclose(model.targets(actions), torch.tensor([[1.0, 1.0, 1.0]]))
    # x negated, then standardised
    assert torch.allclose(model.targets(actions, flip), torch.tensor([[-2.0, 1.0, 1.0]]))


def test_registry_names_views_and_errors():
    assert list(OBJECTIVES) == ["temporal-byol", "instance-byol", "ae", "vae", "bc"]
    assert {n: o.view for n, o in OBJECTIVES.items()} == {"temporal-byol": "pairs", "instance-byol": "frames",
                                                          "ae": "frames", "vae": "frames", "bc": "actions"}
    with pytest.raises(ValueError, match="unknown objective 'simclr'; valid: temporal-byol, instance-byol"):
        get_objective("simclr")
