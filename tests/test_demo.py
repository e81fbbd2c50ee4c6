"""play demo end to end, at a tiny size: every stage runs and the report, table and figures are written."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import pytest

from playful.demo import DemoConfig, demo

TINY = dict(methods=("BC", "PLAY"), play_recordings=2, play_seconds=6, push_demos=3, test_demos=2, pretrain_steps=3,
            bc_steps=3, batch_size=8, workers=0)


@pytest.mark.slow
def test_tiny_demo_writes_report_table_and_figures(tmp_path):
    stages = []
    result = demo(DemoConfig(out=tmp_path / "demo", **TINY), on_stage=stages.append)
    out = tmp_path / "demo"
    assert stages == ["synth", "ingest", "shard", "bc BC", "pretrain PLAY", "bc PLAY", "eval", "report"]
    assert set(result.table["push"]) == {"BC", "PLAY"}
    assert all(v >= 0 for v in result.table["push"].values())
    evals = {m: json.loads((out / "runs" / run / "eval-test.json").read_text())
             for m, run in (("BC", "bc-scratch"), ("PLAY", "bc-from-temporal-byol"))}
    assert {m: e["mse"] for m, e in evals.items()} == result.table["push"]
    assert all(e["split"] == "test" and {r["env"] for r in e["recordings"]} == {"workshop"} for e in evals.values())
    report = (out / "report.md").read_text()
    assert "| task | BC | PLAY |" in report and f"{result.table['push']['BC']:.3f}" in report
    beat = "beat" if result.table["push"]["PLAY"] < result.table["push"]["BC"] else "did not beat"
    assert f"PLAY ({result.table['push']['PLAY']:.4f}) {beat} BC from scratch" in report
    assert "cannot test the paper's claim" in report and "`play experiment`" in report
    arrows, curves = cv2.imread(str(out / "arrows.png")), cv2.imread(str(out / "curves.png"))
    assert arrows is not None and arrows.shape[1] == 4 * 192  # 4 tiles a row
    assert curves is not None and curves.shape[0] == 2 * 500  # BC curves above, pretraining below
    summary = json.loads((out / "demo.json").read_text())
    assert summary["table"] == result.table and set(summary["stage_seconds"]) >= {"synth", "eval"}
    push = json.loads((out / "shards" / "push" / "manifest.json").read_text())["splits"]
    assert push["test"]["envs"] == {"workshop": 2} and "workshop" not in push["train"]["envs"]


def test_demo_refuses_a_full_folder_and_bad_methods(tmp_path):
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="is not empty; pass --overwrite"):
        demo(DemoConfig(out=tmp_path / "demo", **TINY))
    assert (tmp_path / "demo" / "keep.txt").read_text() == "mine"
    with pytest.raises(ValueError, match="choose from BC, PLAY, instance-BYOL, AE, VAE"):
        DemoConfig(methods=("BC", "SimCLR"))


class Stop(Exception):
    pass


def stop_at(name):
    def on_stage(stage):
        if stage == name:
            raise Stop
    return on_stage


def tree(folder):
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes() for p in sorted(folder.rglob("*"))}


def test_demo_marks_its_folder_at_once_and_overwrite_replaces_it(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(Stop):  # an interrupted demo: demo.json says whose folder it is
        demo(DemoConfig(out=out, **TINY), on_stage=stop_at("synth"))
    record = json.loads((out / "demo.json").read_text())
    assert record["format"] == "playful-demo" and record["config"]["out"] == str(out)
    (out / "videos" / "play").mkdir(parents=True)
    (out / "videos" / "play" / "GX010001.MP4").write_bytes(b"video")
    with pytest.raises(Stop):
        demo(DemoConfig(out=out, overwrite=True, seed=4, **TINY), on_stage=stop_at("synth"))
    assert sorted(tree(out)) == ["demo.json"] and json.loads((out / "demo.json").read_text())["config"]["seed"] == 4


def test_demo_overwrite_refuses_folders_it_did_not_make(tmp_path, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("mine")
    (mine / "videos").mkdir()
    other = tmp_path / "other"
    other.mkdir()
    (other / "demo.json").write_text('{"talk": "slides"}')
    marked = tmp_path / "marked"
    with pytest.raises(Stop):
        demo(DemoConfig(out=marked, **TINY), on_stage=stop_at("synth"))
    (marked / "notes.txt").write_text("mine")
    before = tree(tmp_path)
    cases = {mine: r"is not a playful demo folder \(no demo.json\); it holds keep.txt, videos/",
             other: r"is not a playful demo folder \(demo.json has format None\)",
             marked: r"holds a playful demo folder and also notes.txt, which playful did not write there"}
    for out, message in cases.items():
        with pytest.raises(ValueError, match=rf"--out {re.escape(str(out))} {message}"):
            demo(DemoConfig(out=out, overwrite=True, **TINY))
    monkeypatch.chdir(marked)
    with pytest.raises(ValueError, match=r"--out \. is the current folder"):
        demo(DemoConfig(out=Path("."), overwrite=True, **TINY))
    assert tree(tmp_path) == before
