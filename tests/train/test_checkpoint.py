"""``--init``: every objective starts its convs from an ImageNet AlexNet file, an encoder.pt or a policy.pt."""

from __future__ import annotations

import json
import re

import pytest
import torch

from playful.train import TrainConfig, train
from playful.train import checkpoint as ckpt
from playful.train.encoder import CONV_INDEX, AlexNetEncoder, alexnet_features
from playful.train.loop import build_model
from playful.train.objectives import BehaviourCloning

PRETRAINING = ("temporal-byol", "instance-byol", "ae", "vae")


@pytest.fixture(scope="module")
def alexnet_file(tmp_path_factory):
    """A torchvision-layout AlexNet state dict of random tensors: features.{0,3,6,8,10}.* plus a (small) classifier."""
    torch.manual_seed(5)
    state = {f"features.{k}": torch.randn_like(v) for k, v in alexnet_features(5, final_pool=True).state_dict().items()}
    state.update({"classifier.1.weight": torch.randn(8, 4), "classifier.1.bias": torch.randn(8)})
    path = tmp_path_factory.mktemp("imagenet") / "alexnet.pth"
    torch.save(state, path)
    return path, state


def build(objective: str, init: str, tmp_path, **kw):
    # shards=None: the pretraining objectives and BC on stored actions read nothing from the shard set
    return build_model(TrainConfig(objective=objective, init=init, out=tmp_path / "run", **kw), None)


def conv_keys(layers: int) -> list[str]:
    return [f"{i}.{part}" for i in CONV_INDEX[:layers] for part in ("weight", "bias")]


@pytest.mark.parametrize("objective", PRETRAINING)
@pytest.mark.parametrize("layers", [3, 5])
def test_imagenet_init_fills_the_pretraining_encoder(alexnet_file, tmp_path, objective, layers):
    path, state = alexnet_file
    model, init = build(objective, f"imagenet:{path}", tmp_path, layers=layers)
    assert init == f"imagenet:{path} ({layers} convs)"
    own = model.encoder.features.state_dict()
    assert sorted(own) == sorted(conv_keys(layers))
    for key in own:
        assert torch.equal(own[key], state[f"features.{key}"]), key
    if objective.endswith("byol"):  # the momentum target starts equal to the initialised online networks
        for online, target in ((model.encoder, model.target_encoder), (model.projector, model.target_projector)):
            a, b = online.state_dict(), target.state_dict()
            assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_play_i_run_records_its_init_and_starts_from_the_file(play_shards, alexnet_file, tmp_path):
    path, state = alexnet_file
    out = tmp_path / "play-i"
    summary = train(TrainConfig(shards=play_shards, out=out, objective="temporal-byol", init=f"imagenet:{path}",
                                steps=1, lr=1e-12, batch_size=8, image_size=64, workers=0, shuffle=50))
    assert summary.init == f"imagenet:{path} (3 convs)"
    assert json.loads((out / "config.json").read_text())["init"] == summary.init
    assert ckpt.load_state_file(out / ckpt.CHECKPOINT, "c")["init"] == summary.init
    encoder = ckpt.load_state_file(out / ckpt.ENCODER, "e")["state_dict"]
    for key in conv_keys(3):  # lr 1e-12: one step leaves the loaded convs as they were
        assert torch.allclose(encoder[f"features.{key}"], state[f"features.{key}"], atol=1e-9), key


def test_imagenet_file_with_wrong_keys_or_shapes_is_named(alexnet_file, tmp_path):
    path, state = alexnet_file
    missing = tmp_path / "no-conv3.pth"
    torch.save({k: v for k, v in state.items() if not k.startswith("features.6.")}, missing)
    with pytest.raises(ValueError, match=rf"{re.escape(str(missing))}: no tensor 'features.6.weight' \(conv 3\)"):
        build("temporal-byol", f"imagenet:{missing}", tmp_path)
    narrow = tmp_path / "narrow.pth"
    torch.save({**state, "features.3.weight": torch.zeros(96, 64, 5, 5)}, narrow)
    with pytest.raises(ValueError, match=rf"{re.escape(str(narrow))}: 'features.3.weight' has shape \(96, 64, 5, 5\), "
                                         r"expected \(192, 64, 5, 5\)"):
        build("ae", f"imagenet:{narrow}", tmp_path)
    with pytest.raises(ValueError, match="no such file"):
        build("vae", f"imagenet:{tmp_path / 'none.pth'}", tmp_path)


def save_encoder(folder, layers: int, seed: int = 7) -> dict:
    torch.manual_seed(seed)
    state = AlexNetEncoder(layers).state_dict()
    folder.mkdir(parents=True, exist_ok=True)
    ckpt.save(folder / ckpt.ENCODER, {"objective": "ae", "layers": layers, "state_dict": state})
    return state


@pytest.mark.slow
@pytest.mark.parametrize("objective", PRETRAINING)
def test_pretraining_continues_from_an_encoder_of_as_many_layers(tmp_path, objective):
    state = save_encoder(tmp_path / "pre", 4)
    for init in (tmp_path / "pre", tmp_path / "pre" / ckpt.ENCODER):
        model, description = build(objective, str(init), tmp_path, layers=4)
        assert description == f"{tmp_path / 'pre' / ckpt.ENCODER} (4 convs, ae)"
        own = model.encoder.state_dict()
        assert all(torch.equal(own[k], state[k]) for k in state)
    with pytest.raises(ValueError, match=r"encoder\.pt: pretrained 4 convs, but --layers is 3; pass --layers 4"):
        build(objective, str(tmp_path / "pre"), tmp_path, layers=3)


def save_policy(folder, seed: int = 11) -> dict:
    torch.manual_seed(seed)
    state = BehaviourCloning().state_dict()
    folder.mkdir(parents=True, exist_ok=True)
    ckpt.save(folder / ckpt.POLICY, {"objective": "bc", "image_size": 64, "action_space": "stored",
                                     "state_dict": state, "config": {}})
    return state


def test_bc_starts_from_another_policy_convs_but_a_fresh_head(tmp_path):
    source = save_policy(tmp_path / "push")
    torch.manual_seed(0)
    scratch, _ = build("bc", "scratch", tmp_path)
    for init in (tmp_path / "push", tmp_path / "push" / ckpt.POLICY):
        torch.manual_seed(0)
        model, description = build("bc", str(init), tmp_path)
        assert description == f"{tmp_path / 'push' / ckpt.POLICY} (5 convs, bc policy)"
        own = model.state_dict()
        for key in conv_keys(5):
            assert torch.equal(own[f"policy.features.{key}"], source[f"policy.features.{key}"]), key
        for key in ("policy.head.weight", "policy.head.bias"):  # the new task's head: as from scratch
            assert torch.equal(own[key], scratch.state_dict()[key]) and not torch.equal(own[key], source[key])


@pytest.mark.slow
def test_bc_other_run_copies_the_convs_of_a_trained_bc_run(play_shards, tmp_path):
    tiny = dict(shards=play_shards, objective="bc", batch_size=8, image_size=64, workers=0, shuffle=50)
    train(TrainConfig(out=tmp_path / "stack", steps=2, **tiny))
    summary = train(TrainConfig(out=tmp_path / "push", steps=1, lr=1e-12, seed=1, init=str(tmp_path / "stack"), **tiny))
    assert summary.init == f"{tmp_path / 'stack' / ckpt.POLICY} (5 convs, bc policy)"
    before = ckpt.load_state_file(tmp_path / "stack" / ckpt.POLICY, "p")["state_dict"]
    after = ckpt.load_state_file(tmp_path / "push" / ckpt.POLICY, "p")["state_dict"]
    for key in conv_keys(5):
        assert torch.allclose(after[f"policy.features.{key}"], before[f"policy.features.{key}"], atol=1e-9), key
    assert not torch.allclose(after["policy.head.weight"], before["policy.head.weight"])


def test_pretraining_may_start_from_a_policy_first_convs(tmp_path):
    source = save_policy(tmp_path / "bc")
    model, description = build("temporal-byol", str(tmp_path / "bc"), tmp_path)
    assert description.endswith("(3 convs, bc policy)")
    own = model.target_encoder.features.state_dict()
    assert sorted(own) == sorted(conv_keys(3))
    assert all(torch.equal(own[k], source[f"policy.features.{k}"]) for k in own)


def test_init_folder_or_path_without_weights_is_named(tmp_path):
    empty = tmp_path / "unfinished"
    empty.mkdir()
    with pytest.raises(ValueError, match=rf"--init {re.escape(str(empty))}: the folder holds neither "
                                         r"encoder\.pt nor policy\.pt"):
        build("bc", str(empty), tmp_path)
    with pytest.raises(ValueError, match=r"--init 'runs/nothing': no such file or folder; pass scratch, imagenet:PATH"):
        build("temporal-byol", "runs/nothing", tmp_path)
    junk = tmp_path / "weights.pt"
    torch.save({"format": "something"}, junk)
    with pytest.raises(ValueError, match=rf"{re.escape(str(junk))}: format 'something', "
                                         "expected 'playful-encoder' or 'playful-policy'"):
        build("ae", str(junk), tmp_path)


# --- the checkpoint's own checks: tensor checksum, NaN, step ------------------------------------

TINY = dict(objective="ae", steps=2, batch_size=8, image_size=64, workers=0, shuffle=50, log_every=1,
            checkpoint_every=2)


@pytest.fixture
def run(play_shards, tmp_path):
    """A finished 2-step ae run: checkpoint.pt and encoder.pt."""
    out = tmp_path / "run"
    train(TrainConfig(shards=play_shards, out=out, **TINY))
    return out


def resume_run(play_shards, out, **kw):
    return train(TrainConfig(shards=play_shards, out=out, resume=True, **{**TINY, "steps": 3, **kw}))


def flip_a_weight_byte(path) -> None:
    """Flip one byte in the middle of the largest tensor's storage (a zip member torch.load does not check)."""
    import zipfile

    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_len, extra_len = (int.from_bytes(data[info.header_offset + k:info.header_offset + k + 2], "little")
                           for k in (26, 28))
    at = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
    data[at] ^= 0x01
    path.write_bytes(bytes(data))


def resave(path, change) -> None:
    """Rewrite a run file with ``change`` applied and a checksum that matches: damage the checksum cannot see."""
    state = ckpt.load_state_file(path, "run file")
    change(state)
    state["tensors_sha256"] = ckpt.tensors_sha256(state)
    torch.save(state, path)


def test_checkpoints_carry_a_tensor_checksum_that_survives_a_round_trip(run):
    for name in (ckpt.CHECKPOINT, ckpt.ENCODER):
        state = ckpt.load_state_file(run / name, "f")
        assert state["format_version"] == ckpt.FORMAT_VERSION == 2
        assert state["tensors_sha256"] == ckpt.tensors_sha256(state) and len(state["tensors_sha256"]) == 64
    reordered = {"b": torch.ones(2), "a": {2: torch.zeros(1), 1: torch.arange(3)}}
    assert ckpt.tensors_sha256(reordered) == ckpt.tensors_sha256({"a": {1: torch.arange(3), 2: torch.zeros(1)},
                                                                   "b": torch.ones(2)})
    assert ckpt.tensors_sha256(reordered) != ckpt.tensors_sha256({**reordered, "b": torch.ones(2, 1)})


def test_a_flipped_byte_in_the_weights_is_refused_naming_the_file(play_shards, run, tmp_path):
    flip_a_weight_byte(run / ckpt.CHECKPOINT)
    assert ckpt.load_state_file(run / ckpt.CHECKPOINT, "c")["step"] == 2  # torch.load itself sees nothing
    with pytest.raises(ValueError, match=rf"{re.escape(str(run / ckpt.CHECKPOINT))}: its tensors do not match the "
                                         r"tensors_sha256 saved with them \(a different sum\): the file is damaged"):
        resume_run(play_shards, run)
    flip_a_weight_byte(run / ckpt.ENCODER)
    with pytest.raises(ValueError, match=rf"{re.escape(str(run / ckpt.ENCODER))}: its tensors do not match"):
        build("bc", str(run), tmp_path)


@pytest.mark.slow
def test_a_nan_checkpoint_is_named_as_the_file_not_the_learning_rate(play_shards, run, tmp_path):
    resave(run / ckpt.CHECKPOINT, lambda s: s["model"].update({k: torch.full_like(v, float("nan"))
                                                              for k, v in s["model"].items() if v.is_floating_point()}))
    with pytest.raises(ValueError, match=rf"{re.escape(str(run / ckpt.CHECKPOINT))}: \d+ of \d+ tensors hold NaN or "
                                         r"inf \(first /'model'/.*\); this file holds no usable weights") as err:
        resume_run(play_shards, run)
    assert "--lr" not in str(err.value)
    resave(run / ckpt.ENCODER, lambda s: s["state_dict"].update({"features.0.bias": torch.full((64,), float("inf"))}))
    with pytest.raises(ValueError, match=rf"{re.escape(str(run / ckpt.ENCODER))}: 1 of 6 tensors hold NaN or inf "
                                         r"\(first /'state_dict'/'features.0.bias'\)"):
        build("bc", str(run), tmp_path)


def test_weights_holding_nan_are_not_saved(tmp_path):
    path = tmp_path / ckpt.ENCODER
    with pytest.raises(FloatingPointError, match=rf"{re.escape(str(path))}: not saved, 1 of 2 tensors hold NaN"):
        ckpt.save(path, {"objective": "ae", "layers": 1,
                         "state_dict": {"w": torch.ones(2), "b": torch.tensor([0.0, float("nan")])}})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("step", ["three", 2.5, None, True, -1])
def test_a_checkpoint_step_that_is_not_a_whole_number_is_named(play_shards, run, step):
    resave(run / ckpt.CHECKPOINT, lambda s: s.update(step=step))
    with pytest.raises(ValueError, match=rf"{re.escape(str(run / ckpt.CHECKPOINT))}: step is {re.escape(repr(step))}, "
                                         r"expected a whole number of steps >= 0"):
        resume_run(play_shards, run)


def test_a_checkpoint_data_position_of_the_wrong_shape_is_named(play_shards, run):
    resave(run / ckpt.CHECKPOINT, lambda s: s.update(data={"epoch": "0"}))
    with pytest.raises(ValueError, match=rf"{re.escape(str(run / ckpt.CHECKPOINT))}: data is \{{'epoch': '0'\}}"):
        resume_run(play_shards, run)


def test_version_1_files_load_unchecked_with_a_warning_and_version_2_needs_its_checksum(play_shards, run, caplog):
    def downgrade(state):
        state["format_version"] = 1
        del state["tensors_sha256"]

    for name in (ckpt.CHECKPOINT, ckpt.ENCODER):
        state = ckpt.load_state_file(run / name, "f")
        downgrade(state)
        torch.save(state, run / name)
    with caplog.at_level("WARNING", logger="playful.train.checkpoint"):
        assert resume_run(play_shards, run).resumed_from == 2
    assert f"{run / ckpt.CHECKPOINT}: format_version 1 carries no tensor checksum; loaded unchecked" in caplog.text
    state = ckpt.load_state_file(run / ckpt.ENCODER, "f")
    del state["tensors_sha256"]
    torch.save(state, run / ckpt.ENCODER)
    with pytest.raises(ValueError, match=r"encoder\.pt: its tensors do not match the tensors_sha256 saved with them "
                                         r"\(missing\)"):
        ckpt.init_convs(AlexNetEncoder(3).features, str(run), 3)
