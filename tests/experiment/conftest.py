"""The smoke experiment, run once per session: every arm and ablation on the tiny synthetic world."""

from __future__ import annotations

from pathlib import Path

import pytest


def write_imagenet(path: Path, *, seed: int = 0) -> Path:
    """A file in torchvision AlexNet's state-dict layout (random weights): what a user's ImageNet file holds."""
    import torch

    from playful.train.encoder import alexnet_features

    torch.manual_seed(seed)
    state = {f"features.{k}": v for k, v in alexnet_features(5).state_dict().items()}
    state["classifier.6.weight"] = torch.randn(1000, 4096)
    torch.save(state, path)
    return path


@pytest.fixture(scope="session")
def smoke(tmp_path_factory):
    """(config, result) of ``play experiment --preset smoke`` with an ImageNet file."""
    from playful.experiment import ExperimentConfig, experiment

    root = tmp_path_factory.mktemp("experiment")
    config = ExperimentConfig(out=root / "smoke", preset="smoke", imagenet=write_imagenet(root / "alexnet.pth"))
    return config, experiment(config)
