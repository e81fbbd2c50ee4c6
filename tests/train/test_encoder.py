"""The AlexNet stack: torchvision's layout and shapes, prefixes, and copying convs from state dicts."""

from __future__ import annotations

import pytest
import torch

from playful.train.encoder import CONV_INDEX, AlexNetEncoder, Policy, alexnet_features, copy_convs, load_state_file

# torchvision.models.alexnet().features, written out: (index, type, out channels, kernel, stride, padding)
TORCHVISION = [(0, "Conv2d", 64, 11, 4, 2), (1, "ReLU"), (2, "MaxPool2d"), (3, "Conv2d", 192, 5, 1, 2), (4, "ReLU"),
               (5, "MaxPool2d"), (6, "Conv2d", 384, 3, 1, 1), (7, "ReLU"), (8, "Conv2d", 256, 3, 1, 1), (9, "ReLU"),
               (10, "Conv2d", 256, 3, 1, 1), (11, "ReLU"), (12, "MaxPool2d")]


def test_full_stack_is_torchvision_alexnet_features():
    stack = alexnet_features(5, final_pool=True)
    assert len(stack) == len(TORCHVISION)
    for module, spec in zip(stack, TORCHVISION):
        assert type(module).__name__ == spec[1]
        if spec[1] == "Conv2d":
            assert (module.out_channels, module.kernel_size[0], module.stride[0], module.padding[0]) == spec[2:]
        if spec[1] == "MaxPool2d":
            assert (module.kernel_size, module.stride) == (3, 2)


@pytest.mark.parametrize("layers, dim, modules", [(3, 384, 8), (4, 256, 10), (5, 256, 12)])
def test_prefix_ends_with_the_relu_of_its_last_conv(layers, dim, modules):
    enc = AlexNetEncoder(layers)
    assert enc.dim == dim and len(enc.features) == modules
    assert type(enc.features[-1]).__name__ == "ReLU"
    out = enc(torch.randn(2, 3, 112, 112))
    assert out.shape == (2, dim) and (out >= 0).all()  # pooled ReLU features


@pytest.mark.parametrize("size", [64, 112, 224])
def test_policy_maps_frames_to_3d_actions(size):
    assert Policy()(torch.randn(3, 3, size, size)).shape == (3, 3)


def test_layers_out_of_range():
    with pytest.raises(ValueError, match="1..5"):
        alexnet_features(6)


def test_copy_convs_takes_torchvision_keys_and_leaves_later_convs():
    source = alexnet_features(5, final_pool=True)
    state = {f"features.{k}": v for k, v in source.state_dict().items()}
    state["classifier.1.weight"] = torch.zeros(4096, 9216)  # a full torchvision file has a classifier too
    target = alexnet_features(5, final_pool=True)
    before = {k: v.clone() for k, v in target.state_dict().items()}
    copy_convs(target, state, 3, source="x.pt")
    for i, index in enumerate(CONV_INDEX):
        same = torch.equal(target[index].weight, source[index].weight)
        assert same == (i < 3)
        if i >= 3:
            assert torch.equal(target[index].weight, before[f"{index}.weight"])


def test_copy_convs_names_missing_and_misshapen_keys():
    target = alexnet_features(3)
    state = {f"features.{k}": v for k, v in alexnet_features(3).state_dict().items()}
    with pytest.raises(ValueError, match=r"w\.pt: no tensor 'features\.6\.weight'"):
        copy_convs(target, {k: v for k, v in state.items() if not k.startswith("features.6")}, 3, source="w.pt")
    state["features.3.weight"] = torch.zeros(192, 64, 3, 3)
    with pytest.raises(ValueError, match=r"w\.pt: 'features\.3\.weight' has shape \(192, 64, 3, 3\)"):
        copy_convs(target, state, 3, source="w.pt")


def test_load_state_file_refuses_missing_garbage_and_pickles(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_state_file(tmp_path / "none.pt", "weights")
    (tmp_path / "garbage.pt").write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(ValueError, match="garbage.pt: not a loadable weights-only torch file"):
        load_state_file(tmp_path / "garbage.pt", "weights")
    torch.save({"obj": Policy}, tmp_path / "pickle.pt")  # a class reference: weights_only refuses it
    with pytest.raises(ValueError, match="pickle.pt: not a loadable weights-only"):
        load_state_file(tmp_path / "pickle.pt", "weights")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(ValueError, match="list.pt: holds a list"):
        load_state_file(tmp_path / "list.pt", "weights")
