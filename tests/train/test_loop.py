"""The training loop on real synth shards: every objective trains, runs are written, resume is exact."""

from __future__ import annotations

import json

import pytest
import torch

from playful.train import TrainConfig, train
from playful.train.checkpoint import CHECKPOINT, ENCODER, POLICY, load_state_file
from playful.train.loop import lr_at

TINY = dict(steps=4, batch_size=8, image_size=64, workers=0, shuffle=50, log_every=1, checkpoint_every=2)


def tiny(shards, out, **kw) -> TrainConfig:
    return TrainConfig(shards=shards, out=out, **{**TINY, **kw})


@pytest.mark.slow
@pytest.mark.parametrize("objective", ["temporal-byol", "instance-byol", "ae", "vae", "bc"])
def test_every_objective_trains_and_writes_its_run(play_shards, tmp_path, objective):
    out = tmp_path / objective
    summary = train(tiny(play_shards, out, objective=objective))
    assert summary.steps == 4 and summary.resumed_from == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert all(r["loss"] == r["loss"] and r["images_per_s"] > 0 and r["lr"] > 0 for r in rows)
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["objective"] == objective and config["config"]["steps"] == 4
    assert len(config["shards"]["manifest_sha256"]) == 64
    weights = load_state_file(out / (POLICY if objective == "bc" else ENCODER), "weights")
    if objective == "bc":
        assert weights["format"] == "playful-policy" and "policy.head.weight" in weights["state_dict"]
    else:
        assert weights["format"] == "playful-encoder" and weights["layers"] == 3
        assert sorted(weights["state_dict"]) == [f"features.{i}.{p}" for i in (0, 3, 6) for p in ("bias", "weight")]
    assert load_state_file(out / CHECKPOINT, "checkpoint")["step"] == 4


@pytest.mark.slow
def test_pretraining_changes_weights_and_bc_copies_them(play_shards, tmp_path):
    pre = tmp_path / "pre"
    train(tiny(play_shards, pre, objective="temporal-byol"))
    encoder = load_state_file(pre / ENCODER, "encoder")["state_dict"]
    bc = tmp_path / "bc"
    summary = train(tiny(play_shards, bc, objective="bc", init=str(pre), steps=1, lr=1e-12))
    assert "temporal-byol" in summary.init
    policy = load_state_file(bc / POLICY, "policy")["state_dict"]
    for key, value in encoder.items():  # lr 1e-12: one step leaves the copied convs as they were
        assert torch.allclose(policy[f"policy.{key}"], value, atol=1e-9), key
    scratch = TrainConfig(objective="bc", seed=0)
    assert scratch.init == "scratch"


@pytest.mark.slow
def test_resumed_run_ends_with_the_weights_of_an_uninterrupted_one(play_shards, tmp_path):
    whole = tmp_path / "whole"
    train(tiny(play_shards, whole, objective="temporal-byol", steps=6, checkpoint_every=3))

    class Killed(Exception):
        pass

    def kill_after_4(info):
        if info.step == 4:  # the checkpoint of step 3 is on disk; step 4 is lost with the process
            raise Killed

    cut = tmp_path / "cut"
    with pytest.raises(Killed):
        train(tiny(play_shards, cut, objective="temporal-byol", steps=6, checkpoint_every=3), on_step=kill_after_4)
    assert load_state_file(cut / CHECKPOINT, "checkpoint")["step"] == 3
    summary = train(tiny(play_shards, cut, objective="temporal-byol", steps=6, checkpoint_every=3, resume=True))
    assert summary.resumed_from == 3 and summary.steps == 6
    a = load_state_file(whole / CHECKPOINT, "c")["model"]
    b = load_state_file(cut / CHECKPOINT, "c")["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:3]
    steps = [json.loads(line)["step"] for line in (cut / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]  # the lost step 4 was logged, dropped on resume, and logged again


@pytest.mark.slow
def test_same_seed_same_weights_other_seed_other_weights(play_shards, tmp_path):
    runs = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        train(tiny(play_shards, tmp_path / name, objective="bc", steps=2, seed=seed))
        runs[name] = load_state_file(tmp_path / name / POLICY, "p")["state_dict"]["policy.head.weight"]
    assert torch.equal(runs["a"], runs["b"]) and not torch.equal(runs["a"], runs["c"])


@pytest.mark.slow
def test_existing_run_is_refused_without_resume_or_overwrite(play_shards, tmp_path):
    out = tmp_path / "run"
    train(tiny(play_shards, out, objective="ae", steps=1))
    with pytest.raises(ValueError, match="already holds a run .* --resume"):
        train(tiny(play_shards, out, objective="ae", steps=1))
    train(tiny(play_shards, out, objective="ae", steps=1, overwrite=True))


@pytest.mark.slow
def test_resume_with_other_options_names_the_checkpoint_and_the_option(play_shards, tmp_path):
    out = tmp_path / "run"
    train(tiny(play_shards, out, objective="ae", steps=2))
    with pytest.raises(ValueError, match=r"checkpoint\.pt: written with --objective 'ae', but this run has 'vae'"):
        train(tiny(play_shards, out, objective="vae", steps=3, resume=True))
    with pytest.raises(ValueError, match=r"written with --batch-size 8, but this run has 4"):
        train(tiny(play_shards, out, objective="ae", steps=3, batch_size=4, resume=True))


@pytest.mark.slow
def test_corrupt_checkpoint_is_named(play_shards, tmp_path):
    out = tmp_path / "run"
    train(tiny(play_shards, out, objective="ae", steps=2))
    data = (out / CHECKPOINT).read_bytes()
    (out / CHECKPOINT).write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"checkpoint\.pt: not a loadable weights-only torch file"):
        train(tiny(play_shards, out, objective="ae", steps=3, resume=True))


def test_bc_init_errors_name_the_file(play_shards, tmp_path):
    pre = tmp_path / "pre"
    train(tiny(play_shards, pre, objective="ae", steps=1, layers=4))
    with pytest.raises(ValueError, match=r"encoder\.pt: pretrained 4 convs, but --layers is 3"):
        train(tiny(play_shards, tmp_path / "bc", objective="bc", init=str(pre)))
    with pytest.raises(ValueError, match=r"checkpoint\.pt: format 'playful-checkpoint', "
                                         r"expected 'playful-encoder' or 'playful-policy'"):
        train(tiny(play_shards, tmp_path / "bc3", objective="bc", init=str(pre / CHECKPOINT)))


def test_imagenet_init_loads_a_torchvision_state_dict(play_shards, tmp_path):
    # A file in torchvision's AlexNet layout: features.{0,3,6,8,10}.{weight,bias} plus the classifier.
    from playful.train.encoder import alexnet_features

    torch.manual_seed(5)
    features = alexnet_features(5, final_pool=True)
    state = {f"features.{k}": v for k, v in features.state_dict().items()}
    state.update({"classifier.1.weight": torch.zeros(8, 4), "classifier.1.bias": torch.zeros(8)})
    path = tmp_path / "alexnet-owt.pth"
    torch.save(state, path)
    out = tmp_path / "bc"
    summary = train(tiny(play_shards, out, objective="bc", init=f"imagenet:{path}", steps=1, lr=1e-12))
    assert summary.init.endswith("(5 convs)")
    policy = load_state_file(out / POLICY, "p")["state_dict"]
    for i in (0, 3, 6, 8, 10):
        assert torch.allclose(policy[f"policy.features.{i}.weight"], state[f"features.{i}.weight"], atol=1e-9)
    with pytest.raises(ValueError, match="no such file"):
        train(tiny(play_shards, tmp_path / "x", objective="bc", init=f"imagenet:{tmp_path / 'none.pth'}"))


def metrics(out) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_bc_val_curve_is_logged_every_n_steps_and_at_the_last(play_shards, tmp_path):
    from playful.train.evaluation import load_policy_model, split_mse

    out = tmp_path / "bc"
    modes = []
    train(tiny(play_shards, out, objective="bc", steps=5, log_every=3, val_every=2),
          on_step=lambda info: modes.append(info.model.training))
    rows = metrics(out)
    assert [(r["step"], sorted(r)) for r in rows] == [
        (2, ["step", "val_mse"]),  # a validation step without a log row gets its own
        (3, ["direction", "images_per_s", "loss", "lr", "mse", "seconds", "step"]),
        (4, ["step", "val_mse"]),
        (5, ["direction", "images_per_s", "loss", "lr", "mse", "seconds", "step", "val_mse"])]  # merged
    assert modes == [True] * 5  # back in train mode after every validation
    model, _ = load_policy_model(out)
    assert rows[-1]["val_mse"] == pytest.approx(split_mse(model, play_shards, "val", 64, torch.device("cpu"), 8),
                                                rel=1e-5)
    assert rows[0]["val_mse"] > 0 and rows[0]["val_mse"] != rows[-1]["val_mse"]  # the curve moves as BC trains


@pytest.mark.slow
def test_validation_changes_neither_the_weights_nor_resume(play_shards, tmp_path):
    plain = tmp_path / "plain"
    train(tiny(play_shards, plain, objective="bc", steps=6, checkpoint_every=3))

    class Killed(Exception):
        pass

    def kill_after_4(info):
        if info.step == 4:
            raise Killed

    cut = tmp_path / "cut"
    with pytest.raises(Killed):
        train(tiny(play_shards, cut, objective="bc", steps=6, checkpoint_every=3, val_every=2), on_step=kill_after_4)
    train(tiny(play_shards, cut, objective="bc", steps=6, checkpoint_every=3, val_every=2, resume=True))
    a = load_state_file(plain / CHECKPOINT, "c")["model"]
    b = load_state_file(cut / CHECKPOINT, "c")["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    val = [(r["step"], "val_mse" in r) for r in metrics(cut)]
    assert val == [(1, False), (2, True), (3, False), (4, True), (5, False), (6, True)]
    assert [r["loss"] for r in metrics(cut)] == [r["loss"] for r in metrics(plain)]


@pytest.mark.slow
def test_shards_without_a_val_split_warn_once_and_train(synth_catalog, tmp_path, caplog):
    from tests.helpers import build_shards

    shards = build_shards(synth_catalog, tmp_path / "shards", val=0.0)
    with caplog.at_level("WARNING", logger="playful.train.loop"):
        train(tiny(shards, tmp_path / "bc", objective="bc", steps=3, val_every=1))
    warnings = [r.getMessage() for r in caplog.records if r.name == "playful.train.loop"]
    assert len(warnings) == 1 and "--val-every 1: no validation, no 'val' shards" in warnings[0]
    assert all("val_mse" not in r for r in metrics(tmp_path / "bc")) and len(metrics(tmp_path / "bc")) == 3


def test_too_large_a_batch_is_a_clear_error(play_shards, tmp_path):
    with pytest.raises(ValueError, match="gave no batch of 500"):
        train(tiny(play_shards, tmp_path / "run", objective="bc", batch_size=500))


def test_lr_schedule_warms_up_then_decays_to_zero():
    config = TrainConfig(steps=100, warmup_steps=10, lr=1.0)
    assert lr_at(0, config) == pytest.approx(0.1) and lr_at(9, config) == pytest.approx(1.0)
    assert lr_at(10, config) == pytest.approx(1.0) and lr_at(55, config) == pytest.approx(0.5)
    assert lr_at(100, config) == pytest.approx(0.0, abs=1e-12)


def test_config_errors_name_the_option():
    with pytest.raises(ValueError, match="--image-size 8 is not valid"):
        TrainConfig(image_size=8)
    with pytest.raises(ValueError, match="--val-every 5 applies to --objective bc .* pass --val-every 0 for ae"):
        TrainConfig(objective="ae", val_every=5)
    with pytest.raises(ValueError, match="--val-every -1 is not valid: must be >= 0"):
        TrainConfig(objective="bc", val_every=-1)
    assert TrainConfig(init="runs/x").init == "runs/x"  # any objective may start from weights; checked at train()
    assert TrainConfig().val_every == 0 and TrainConfig(objective="bc", val_every=5).val_every == 5
    with pytest.raises(ValueError, match="--device 'tpu' is not valid; choose one of auto, cpu, cuda"):
        TrainConfig(device="tpu")
    assert TrainConfig().steps == 4500 and TrainConfig(objective="bc").steps == 1000
    assert TrainConfig().batch_size == 64 and TrainConfig().image_size == 224 and TrainConfig().layers == 3


@pytest.mark.slow
def test_sigkilled_cli_run_resumes_to_the_uninterrupted_weights(play_shards, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    def cmd(out, *extra):
        return [sys.executable, "-m", "playful.cli", "train", str(play_shards), "--objective", "bc", "--out", str(out),
                "--steps", "80", "--checkpoint-every", "20", "--batch-size", "8", "--image-size", "64",
                "--workers", "1", "-q", *extra]

    subprocess.run(cmd(tmp_path / "whole"), check=True, timeout=300)
    proc = subprocess.Popen(cmd(tmp_path / "cut"))
    deadline = time.monotonic() + 120
    while not (tmp_path / "cut" / CHECKPOINT).exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    cut_at = load_state_file(tmp_path / "cut" / CHECKPOINT, "c")["step"]
    assert proc.returncode == -signal.SIGKILL and cut_at < 80  # killed part-way, not after the end
    subprocess.run(cmd(tmp_path / "cut", "--resume"), check=True, timeout=300)
    a = load_state_file(tmp_path / "whole" / CHECKPOINT, "c")["model"]
    b = load_state_file(tmp_path / "cut" / CHECKPOINT, "c")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
