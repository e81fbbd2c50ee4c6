"""play eval: the reported MSE equals one computed by hand from the shards, per recording too."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import webdataset as wds

from playful.train import EvalConfig, TrainConfig, evaluate, train
from playful.train.augment import center_view
from playful.train.evaluation import EvalResult, load_policy_model

EVAL_ROW_KEYS = ("recording", "env", "samples", "moving_samples", "mse", "cosine", "angle_deg")  # eval-<split>.json


@pytest.fixture(scope="module")
def bc_run(play_shards, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "bc"
    train(TrainConfig(shards=play_shards, out=out, objective="bc", steps=3, batch_size=8, image_size=64, workers=0))
    return out


def reference_errors(run, shards, split):
    """(recording, squared error (3,)) per valid-action sample, read with plain webdataset."""
    model, _ = load_policy_model(run)
    manifest = json.loads((shards / "manifest.json").read_text())
    urls = [str(shards / s["name"]) for s in manifest["shards"] if s["split"] == split]
    out = []
    for sample in wds.WebDataset(urls, shardshuffle=False):
        meta = json.loads(sample["json"])
        if meta["is_context"] or not meta["action_valid"]:
            continue
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(sample["jpg"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        image = torch.from_numpy(rgb).permute(2, 0, 1)[None]
        with torch.no_grad():
            pred = model.policy(center_view(image, 64))[0]
        out.append((meta["recording_name"], (pred - torch.tensor(meta["action"])).square()))
    return out


def test_eval_mse_matches_a_hand_computation(bc_run, play_shards):
    result = evaluate(EvalConfig(run=bc_run, shards=play_shards, split="val"))
    errors = reference_errors(bc_run, play_shards, "val")
    assert result.samples == len(errors) == 39  # 40 frames in the val recording; the last has no action
    expected = torch.stack([e for _, e in errors]).mean().item()
    assert result.mse == pytest.approx(expected, rel=1e-4)
    assert sum(r.samples for r in result.recordings) == result.samples
    assert [r.recording for r in result.recordings] == sorted({name for name, _ in errors})
    assert -1 <= result.cosine <= 1 and 0 <= result.angle_deg <= 180
    saved = json.loads((bc_run / "eval-val.json").read_text())
    assert saved["mse"] == result.mse and saved["split"] == "val"
    assert [sorted(r) for r in saved["recordings"]] == [sorted(EVAL_ROW_KEYS)] * len(result.recordings)
    assert EvalResult.from_json_dict(saved) == result  # the file is the result, whole


def test_eval_errors_name_the_problem(bc_run, play_shards, tmp_path):
    with pytest.raises(ValueError, match=r"policy\.pt: no such file"):
        evaluate(EvalConfig(run=tmp_path, shards=play_shards))
    with pytest.raises(ValueError, match="no 'test' shards"):
        evaluate(EvalConfig(run=bc_run, shards=play_shards, split="test"))
    with pytest.raises(ValueError, match="--split 'dev' is not valid"):
        EvalConfig(run=bc_run, split="dev")


def test_split_mse_is_the_eval_figure_and_keeps_the_model_mode(bc_run, play_shards):
    from playful.train.evaluation import split_mse

    expected = evaluate(EvalConfig(run=bc_run, shards=play_shards, split="val")).mse
    model, _ = load_policy_model(bc_run)
    model.train()
    assert split_mse(model, play_shards, "val", 64, torch.device("cpu"), 16) == pytest.approx(expected, rel=1e-6)
    assert model.training and all(m.training for m in model.modules())
    model.eval()
    split_mse(model, play_shards, "val", 64, torch.device("cpu"), 16)
    assert not model.training
