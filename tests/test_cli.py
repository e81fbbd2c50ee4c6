"""The ``play`` command line, driven through Typer's CliRunner."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from playful.cli import _names, app
from playful.demo_config import DemoConfig
from playful.experiment.config import ExperimentConfig
from playful.ingest.config import IngestConfig
from playful.ingest.vo.mask import parse_mask
from playful.shards.config import ShardConfig, parse_bytes
from playful.synth.config import SynthConfig, parse_size
from playful.train import EvalConfig, TrainConfig

runner = CliRunner()


def test_help_lists_every_command():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    commands = result.output.split("Commands")[1]
    for working in ("demo", "synth", "ingest", "shard", "verify", "inspect", "train", "eval"):
        assert working in commands


def test_every_option_of_every_command_is_explained():
    import typer.main

    group = typer.main.get_command(app)
    for name, command in group.commands.items():
        assert command.help, name
        for param in command.params:
            assert getattr(param, "help", None), f"play {name}: {param.name} has no help text"
    result = runner.invoke(app, ["synth", "--help"], env={"COLUMNS": "240"})
    assert "default: 320x240" in result.output and "frames/s" in result.output


# What each command does to a flag's value before its config gets it; the other flags go in as they are.
PARSED = {("synth", "size"): parse_size, ("synth", "env"): _names, ("ingest", "mask"): parse_mask,
          ("shard", "shard_size"): parse_bytes, ("shard", "test_envs"): _names, ("demo", "methods"): _names,
          ("experiment", "tasks"): _names, ("experiment", "test_envs"): _names}
CONFIGS = {"synth": SynthConfig, "ingest": IngestConfig, "shard": ShardConfig, "verify": ShardConfig,
           "train": TrainConfig, "eval": EvalConfig, "demo": DemoConfig, "experiment": ExperimentConfig}
FIELDS = {("verify", "shards"): "out"}  # verify's default folder is the one play shard writes
CLI_ONLY = {"quiet", "as_json"}  # flags of the command line alone, with no config field


def test_every_default_is_read_from_its_config_field():
    import inspect

    import typer.main

    checked = set()
    for name, command in typer.main.get_command(app).commands.items():
        made = inspect.signature(command.callback).parameters  # the Typer OptionInfo / ArgumentInfo of each
        for param in command.params:
            if param.required or param.name in CLI_ONLY:
                continue
            where = f"play {name} {param.opts[0]}"
            source = getattr(made[param.name].default, "config_field", None)
            assert source is not None, (f"{where}: its default {param.default!r} is written in cli.py; take it "
                                        f"from {CONFIGS[name].__name__} with cli._option or cli._argument")
            config, field_name = source
            assert (config, field_name) == (CONFIGS[name], FIELDS.get((name, param.name), param.name)), where
            field_default = config.__dataclass_fields__[field_name].default
            parsed = PARSED.get((name, param.name), lambda value: value)(param.default)
            assert parsed == field_default and type(parsed) is type(field_default), (where, parsed, field_default)
            checked.add(name)
    assert checked == set(CONFIGS)


def test_errors_and_summaries_do_not_wrap_off_a_terminal(tmp_path):
    # rich wrapped at 80 columns (or $COLUMNS) when stderr is not a terminal; a narrow COLUMNS shows none is used.
    narrow = {"COLUMNS": "40"}
    long = tmp_path / ("x" * 150)
    missing = long / "missing"
    result = runner.invoke(app, ["ingest", str(missing)], env=narrow)  # the app's own error
    assert result.exit_code == 2 and f"error: {missing} does not exist; give a folder" in result.output
    flag = "--" + "y" * 150
    result = runner.invoke(app, ["synth", str(long), flag], env=narrow)  # a usage error, from Typer
    assert result.exit_code == 2 and f"Error: No such option: {flag}\n" in result.output
    result = runner.invoke(app, ["synth", str(long / "v"), "--recordings", "1", "--seconds", "1", "--env", "lab",
                                 "--workers", "1"], env=narrow)
    assert result.exit_code == 0, result.output
    assert f"play synth -> {long / 'v'}\n" in result.output  # the summary's title
    header = next(line for line in result.output.splitlines() if "recordings" in line)
    assert all(col in header for col in ("frames", "video s", "wall s", "frames/s"))  # one row, not wrapped


def test_synth_writes_a_run(tmp_path):
    result = runner.invoke(app, ["synth", str(tmp_path / "v"), "--recordings", "2", "--seconds", "1",
                                 "--env", "lab", "--workers", "1"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "v" / "synth.json").read_text())
    assert [r["number"] for r in manifest["recordings"]] == [1, 2]
    assert sorted(p.name for p in (tmp_path / "v" / "lab").glob("*.MP4")) == ["GX010001.MP4", "GX010002.MP4"]
    assert "frames/s" in result.output  # the summary table


def test_bad_arguments_fail_before_any_work(tmp_path):
    for args, message in ((["--size", "321x240"], "even width"), (["--fps", "0"], "--fps"),
                          (["--size", "big"], "WIDTHxHEIGHT"), (["--kind", "dance"], "play, push, stack")):
        result = runner.invoke(app, ["synth", str(tmp_path / "v"), *args])
        assert result.exit_code == 2, args
        assert message in " ".join(result.output.split())
    assert not (tmp_path / "v").exists()


def test_unwritable_out_is_reported(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = runner.invoke(app, ["synth", str(blocker / "sub")])
    assert result.exit_code == 2
    assert "is not writable" in " ".join(result.output.split())


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("playful ")


def test_ingest_runs_reports_and_fails_on_bad_files(tmp_path):
    videos = tmp_path / "videos"
    assert runner.invoke(app, ["synth", str(videos), "--recordings", "1", "--seconds", "1", "--env", "lab",
                               "-q"]).exit_code == 0
    result = runner.invoke(app, ["ingest", str(videos), "--out", str(tmp_path / "cat"), "--fps", "5"],
                           env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "frames/s" in result.output and (tmp_path / "cat" / "recordings.parquet").exists()
    assert "poses sidecar:tum: 1 recording, 5 of 5 frames posed (100.0 %)" in result.output
    (videos / "lab" / "broken.mp4").write_bytes(b"not a video at all")
    result = runner.invoke(app, ["ingest", str(videos), "--out", str(tmp_path / "cat"), "--fps", "5"],
                           env={"COLUMNS": "200"})
    assert result.exit_code == 1
    assert "broken.mp4" in result.output and "skipped" in result.output


def test_ingest_summary_counts_posed_frames_and_names_recordings_with_few():
    from playful.cli import _pose_lines
    from playful.ingest.catalog import RecordingRow

    common = {"id": "0", "source_files": ["x.MP4"], "env": "e", "task": "play", "settings": "{}",
              "software_version": "t"}
    rows = [RecordingRow.from_dict(common | r) for r in (
            {"status": "ok", "name": "a", "pose_source": "vo+imu", "frames_kept": 100, "poses_valid": 99},
            {"status": "ok", "name": "b", "pose_source": "vo+imu", "frames_kept": 50, "poses_valid": 50,
             "warnings": ["b: the lens does not fit (epipolar error 3.1 px); check --calib"]},
            {"status": "ok", "name": "c", "pose_source": "vo", "frames_kept": 61, "poses_valid": 44},
            {"status": "ok", "name": "d", "pose_source": "none", "frames_kept": 10, "poses_valid": 0},
            {"status": "failed", "name": "e", "error": "truncated"})]
    assert _pose_lines(rows) == ["poses none: 1 recording, 10 frames without poses",
                                 "poses vo: 1 recording, 44 of 61 frames posed (72.1 %)",
                                 "poses vo+imu: 2 recordings, 149 of 150 frames posed (99.3 %)",
                                 "[yellow]few poses[/] c: 44 of 61 frames posed (vo)",
                                 "[yellow]warning[/] b: the lens does not fit (epipolar error 3.1 px); check --calib"]


def test_ingest_bad_options_name_the_flag(tmp_path):
    for args, message in ((["--fps", "0"], "--fps"), (["--poses", "magic"], "auto, sidecar, none, vo"),
                          (["--action-norm", "max"], "run-max, unit, none"), (["--mask", "0.5,0.2"], "--mask"),
                          (["--calib", str(tmp_path / "nope.json")], "--calib"), (["--vo-fps", "0"], "--vo-fps"),
                          (["--vo-size", "10"], "--vo-size")):
        result = runner.invoke(app, ["ingest", str(tmp_path), *args])
        assert result.exit_code == 2 and message in " ".join(result.output.split()), result.output
    result = runner.invoke(app, ["ingest", str(tmp_path / "missing")])
    assert result.exit_code == 2 and "does not exist" in " ".join(result.output.split())


def test_ingest_vo_flags_reach_the_odometry(tmp_path):
    import pyarrow.parquet as pq

    videos = tmp_path / "videos"
    assert runner.invoke(app, ["synth", str(videos), "--recordings", "1", "--seconds", "2", "--env", "lab",
                               "-q"]).exit_code == 0
    sources = {}
    for flag in ("--vo-imu", "--no-vo-imu"):
        out = tmp_path / flag
        result = runner.invoke(app, ["ingest", str(videos), "--out", str(out), "--poses", "vo", flag,
                                     "--vo-fps", "8", "--vo-size", "120", "-q"])
        assert result.exit_code == 0, result.output
        table = pq.read_table(out / "recordings.parquet")
        sources[flag] = table.column("pose_source").to_pylist()
        settings = json.loads(table.column("settings")[0].as_py())["vo"]
        assert (settings["fps"], settings["size"], settings["imu"]) == (8.0, 120, flag == "--vo-imu")
    assert sources == {"--vo-imu": ["vo+imu"], "--no-vo-imu": ["vo"]}


@pytest.mark.slow
def test_shard_verify_inspect_from_the_command_line(synth_catalog, tmp_path):
    shards = tmp_path / "shards"
    result = runner.invoke(app, ["shard", str(synth_catalog), "--out", str(shards), "--val", "0.25",
                                 "--shard-size", "1MB", "--license", "CC-BY-4.0"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "train" in result.output and "pairs" in result.output
    result = runner.invoke(app, ["verify", str(shards)])
    assert result.exit_code == 0 and "ok" in result.output, result.output
    summary = json.loads(runner.invoke(app, ["inspect", str(shards), "--json"]).stdout)
    splits = summary["splits"]
    assert summary["kind"] == "shards" and splits["train"]["samples"] + splits["val"]["samples"] == 160
    catalog = json.loads(runner.invoke(app, ["inspect", str(synth_catalog), "--json"]).stdout)
    assert catalog["kind"] == "catalog" and catalog["frames"] == 160 and catalog["ok"] == 4
    assert 1.0 <= catalog["action"]["max_norm"] < 1.5  # run-max: the 98th percentile step has norm 1
    again = runner.invoke(app, ["shard", str(synth_catalog), "--out", str(shards), "--fraction", "0.5"])
    assert again.exit_code == 2 and "overwrite" in again.output
    (shards / "train-000000.tar").write_bytes(b"garbage")
    broken = runner.invoke(app, ["verify", str(shards)])
    assert broken.exit_code == 1 and "train-000000.tar" in broken.output


def test_inspect_refuses_other_folders(tmp_path):
    result = runner.invoke(app, ["inspect", str(tmp_path)])
    assert result.exit_code == 2 and "neither a catalog" in " ".join(result.output.split())



@pytest.mark.slow
def test_train_eval_and_their_errors(play_shards, tmp_path):
    run = tmp_path / "bc"
    args = ["train", str(play_shards), "--objective", "bc", "--out", str(run), "--steps", "2", "--batch-size", "8",
            "--image-size", "64", "--workers", "0"]
    wide = {"COLUMNS": "300"}
    result = runner.invoke(app, args, env=wide)
    assert result.exit_code == 0, result.output
    assert "bc: 2 steps" in result.output and (run / "policy.pt").exists()
    again = runner.invoke(app, args, env=wide)
    assert again.exit_code == 2 and "already holds a run" in again.output
    ev = runner.invoke(app, ["eval", str(run), str(play_shards), "--split", "val", "--json"])
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.output)["samples"] == 39
    table = runner.invoke(app, ["eval", str(run), str(play_shards), "--split", "val"], env={"COLUMNS": "200"})
    assert table.exit_code == 0 and "all" in table.output and "MSE" in table.output
    bad = runner.invoke(app, ["train", str(play_shards), "--objective", "simclr"], env=wide)
    assert bad.exit_code == 2 and "unknown objective 'simclr'" in bad.output
    missing = runner.invoke(app, ["eval", str(tmp_path / "nothing"), str(play_shards)], env=wide)
    assert missing.exit_code == 2 and "policy.pt" in missing.output


@pytest.mark.slow
def test_train_val_every_and_init_reach_the_run(play_shards, tmp_path):
    wide = {"COLUMNS": "300"}
    base = ["train", str(play_shards), "--steps", "2", "--batch-size", "8", "--image-size", "64", "--workers", "0"]
    result = runner.invoke(app, [*base, "--objective", "bc", "--out", str(tmp_path / "a"), "--val-every", "1"],
                           env=wide)
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "val_mse" in r] == [1, 2]
    other = runner.invoke(app, [*base, "--objective", "bc", "--out", str(tmp_path / "b"),
                                "--init", str(tmp_path / "a")], env=wide)
    assert other.exit_code == 0, other.output
    assert "(5 convs, bc policy)" in json.loads((tmp_path / "b" / "config.json").read_text())["init"]
    bad = runner.invoke(app, [*base, "--objective", "ae", "--val-every", "5"], env=wide)
    assert bad.exit_code == 2 and "--val-every 5 applies to --objective bc" in bad.output
    assert TrainConfig.val_every == 0 and "--val-every" in runner.invoke(app, ["train", "--help"], env=wide).output


def test_demo_output_ends_with_the_table_not_a_stale_progress_bar(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import playful.demo
    from playful.demo import DemoResult

    def fake_demo(config, on_stage=None, on_step=None):
        on_stage("bc BC")
        for k in range(1, 401, 100):
            on_step(SimpleNamespace(step=k, steps=400, loss=0.5, images_per_s=100.0))
        on_stage("report")
        return DemoResult(str(config.out), {"push": {"BC": 0.04, "PLAY": 0.03, "instance-BYOL": 0.035}}, {},
                          {"bc BC": 1.0, "report": 0.5}, str(config.out / "report.md"))

    monkeypatch.setattr(playful.demo, "demo", fake_demo)
    result = runner.invoke(app, ["demo", "--out", str(tmp_path / "d")], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "/400" not in result.output and "report " not in result.output.splitlines()[0]
    assert "0.0400" in result.output and "0.0300" in result.output
    assert result.output.rstrip().endswith("report.md")


def test_overwrite_refuses_what_playful_did_not_make(synth_catalog, play_shards, tmp_path, monkeypatch):
    import shutil

    catalog = tmp_path / "project" / "catalog"
    shutil.copytree(synth_catalog, catalog)
    (tmp_path / "project" / "notes.txt").write_text("mine")
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "img.jpg").write_bytes(b"jpeg")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "policy.pt").write_bytes(b"someone else's")
    before = {str(p): p.read_bytes() if p.is_file() else None for p in sorted(tmp_path.rglob("*"))}
    monkeypatch.chdir(tmp_path / "project")
    cases = {
        ("shard", str(catalog), "--out", str(catalog)): "is the catalog it reads",
        ("shard", str(catalog), "--out", str(tmp_path / "project")): "holds (catalog) the catalog it reads",
        ("shard", str(synth_catalog), "--out", "."): "--out . is the current folder",
        ("shard", str(synth_catalog), "--out", str(tmp_path / "photos")):
            "is not a playful shard set (no manifest.json); it holds img.jpg",
        ("train", str(play_shards), "--out", str(tmp_path / "models"), "--steps", "1"):
            "is not a playful run folder (no config.json); it holds policy.pt",
        ("demo", "--out", str(tmp_path / "photos")): "is not a playful demo folder (no demo.json); it holds img.jpg",
        ("demo", "--out", "."): "--out . is the current folder",
    }
    for args, message in cases.items():
        result = runner.invoke(app, [*args, "--overwrite"], env={"COLUMNS": "400"})
        output = " ".join(result.output.split())
        assert result.exit_code == 2 and message in output and "empty name" not in output, (args, result.output)
    after = {str(p): p.read_bytes() if p.is_file() else None for p in sorted(tmp_path.rglob("*"))}
    assert after == before
