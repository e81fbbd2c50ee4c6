import math

import pytest
import torch

from playful.experiment.probe import encoder_from_file, imagenet_encoder, linear_probe, random_encoder
from tests.experiment.conftest import write_imagenet


def test_random_encoders_are_fixed_by_their_seed():
    a, b, c = random_encoder(3, 0), random_encoder(3, 0), random_encoder(3, 1)
    assert torch.equal(a.features[0].weight, b.features[0].weight)
    assert not torch.equal(a.features[0].weight, c.features[0].weight)


def test_imagenet_encoder_holds_the_files_convs(tmp_path):
    path = write_imagenet(tmp_path / "alexnet.pth", seed=3)
    state = torch.load(path, weights_only=True)
    encoder = imagenet_encoder(path, 4)
    assert encoder.dim == 256
    assert torch.equal(encoder.features[8].weight, state["features.8.weight"])
    torch.save({"classifier.6.weight": torch.zeros(2)}, tmp_path / "wrong.pth")
    with pytest.raises(ValueError, match="wrong.pth"):
        imagenet_encoder(tmp_path / "wrong.pth", 3)


@pytest.mark.slow
def test_probes_of_a_pretrained_and_a_random_encoder_score_every_split(smoke):
    config, result = smoke
    shards = config.out / "data" / "shards" / "push"
    encoder_file = next(config.out.glob("runs/temporal-byol-l3-f100-s0-*/encoder.pt"))
    pretrained = linear_probe(encoder_from_file(encoder_file), shards, image_size=64)
    random = linear_probe(random_encoder(3, 0), shards, image_size=64)
    for probe in (pretrained, random):
        assert probe.features == 384 and probe.samples["train"] > probe.samples["test"] > 0
        assert all(math.isfinite(v) and v > 0 for v in (probe.train_mse, probe.val_mse, probe.test_mse))
    # The report's numbers are these: computed, not copied.
    reported = result.results["diagnostics"]["probes"]["push"]["random (3 convs)"]
    assert reported["test_mse"] == pytest.approx(random.test_mse)
