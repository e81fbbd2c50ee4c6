"""``play ingest`` end to end on synthetic and real GoPro recordings: values, bad input, resume, kills."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from playful.atomic import PARTIAL
from playful.geometry import relative_actions
from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.actions import RUN_MAX_PERCENTILE
from playful.synth import SynthConfig, synth
from tests.helpers import read_tum

FPS = 10


def frames_of(out, row) -> dict:
    return pq.read_table(cat.frames_path(out, row.id)).to_pydict()


def rows_by_name(out) -> dict[str, cat.RecordingRow]:
    return {r.name: r for r in cat.read_recordings(out)}


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """Two play recordings (kitchen, office) and a chaptered one (lab: GX010003 + GX020003 + GX030003)."""
    root = tmp_path_factory.mktemp("videos")
    synth(SynthConfig(out=root, recordings=2, seconds=3.0, fps=FPS, env=("kitchen", "office"), seed=11))
    synth(SynthConfig(out=root / "chaptered", recordings=1, seconds=2.5, fps=FPS, env=("lab",), seed=12,
                      chapter_seconds=1.0, first_number=3))
    (root / "chaptered" / "synth.json").unlink()
    return root


@pytest.fixture(scope="module")
def catalog_full_rate(videos, tmp_path_factory):
    out = tmp_path_factory.mktemp("catalog")
    summary = ingest(IngestConfig(videos=videos, out=out, fps=FPS, size=128, action_norm="run-max", workers=1))
    return out, summary


def test_every_recording_is_ingested(catalog_full_rate):
    out, summary = catalog_full_rate
    assert summary.ok == 3 and not summary.failed and summary.frames == 30 + 30 + 25
    rows = rows_by_name(out)
    assert set(rows) == {"GX010001", "GX010002", "GX010003"}
    assert [rows[n].env for n in ("GX010001", "GX010002", "GX010003")] == ["kitchen", "office", "lab"]
    lab = rows["GX010003"]
    assert [os.path.basename(p) for p in lab.source_files] == ["GX010003.MP4", "GX020003.MP4", "GX030003.MP4"]
    assert lab.frames_kept == 25 and lab.poses_valid == 25 and lab.telemetry and lab.pose_source == "sidecar:tum"
    assert lab.codec == "h264" and (lab.width, lab.height) == (320, 240) and lab.duration == pytest.approx(2.5)


def test_actions_equal_the_ground_truth(catalog_full_rate, videos):
    out, _ = catalog_full_rate
    for name, folder in (("GX010001", "kitchen"), ("GX010003", "chaptered/lab")):
        row = rows_by_name(out)[name]
        frames = frames_of(out, row)
        t, T = read_tum(videos / folder / f"{name}.tum")
        assert np.allclose(frames["time"], t, atol=1e-9)
        assert set(frames["pose_segment"]) == {None} and set(frames["pose_quality"]) == {None}  # VO only
        assert np.allclose(np.array(frames["pose"])[:, :3], T[:, :3, 3], atol=1e-9)
        trans, rot = relative_actions(T)
        raw = np.array(frames["raw_action"][:-1], dtype=float)
        assert np.abs(raw - trans).max() < 1e-6 and np.abs(np.array(frames["rot_delta"][:-1]) - rot).max() < 1e-6
        norms = np.linalg.norm(trans, axis=1)
        scale = np.percentile(norms[norms > 0], RUN_MAX_PERCENTILE)  # run-max: a robust maximum
        assert row.action_scale == pytest.approx(scale)
        assert np.abs(np.array(frames["action"][:-1]) - trans / scale).max() < 1e-6
        assert frames["action_valid"] == [True] * (len(t) - 1) + [False] and frames["action"][-1] is None


def test_frames_carry_jpeg_telemetry_and_gripper(catalog_full_rate):
    import cv2

    out, _ = catalog_full_rate
    frames = frames_of(out, rows_by_name(out)["GX010002"])
    img = cv2.imdecode(np.frombuffer(frames["jpeg"][0], np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (128, 171, 3) and (frames["width"][0], frames["height"][0]) == (171, 128)  # 320x240 -> 170.7
    assert frames["frame_index"] == list(range(30)) and frames["source_index"] == list(range(30))
    assert np.allclose(frames["time"], np.arange(30) / FPS)
    assert all(g is not None and 0 <= g <= 1 for g in frames["gripper"])
    assert np.allclose(np.linalg.norm(np.array(frames["gravity"]), axis=1), 1, atol=1e-3)
    assert frames["imu_samples"][:-1] == [20] * 29
    q = np.array(frames["imu_orientation"])
    assert np.allclose(q[0], [0, 0, 0, 1], atol=1e-4)  # CORI starts at the capture's first camera


def test_lower_rate_keeps_every_other_frame_and_spans_two_steps(videos, tmp_path):
    summary = ingest(IngestConfig(videos=videos / "kitchen", out=tmp_path, fps=5, size=64, action_norm="none",
                                  workers=1))
    (row,) = summary.rows
    frames = frames_of(tmp_path, row)
    assert frames["source_index"] == list(range(0, 30, 2)) and np.allclose(frames["time"], np.arange(15) / 5)
    _, T = read_tum(videos / "kitchen" / "GX010001.tum")
    trans, _ = relative_actions(T[::2])
    assert np.abs(np.array(frames["action"][:-1]) - trans).max() < 1e-6  # norm none: action == raw


@pytest.mark.slow
def test_real_gopro_files_ingest_with_telemetry(gopro_dir, tmp_path):
    videos = tmp_path / "gopro"
    videos.mkdir()
    for name in ("karma.mp4", "max-heromode.mp4"):
        shutil.copy(gopro_dir / name, videos / name)
    summary = ingest(IngestConfig(videos=videos, out=tmp_path / "cat", fps=5, workers=2))
    assert summary.ok == 2, summary.failed
    rows = rows_by_name(tmp_path / "cat")
    heromode = rows["max-heromode"]
    # no sidecar: --poses auto falls back to visual odometry, IMU-aided by the camera's CORI
    assert heromode.telemetry and heromode.pose_source == "vo+imu" and heromode.env == "gopro"
    assert heromode.frames_kept == int(np.ceil(315 / 29.97 * 5))  # the first frame at or after each 0.2 s
    frames = frames_of(tmp_path / "cat", heromode)
    assert all(v is not None for v in frames["imu_orientation"]) and all(v is not None for v in frames["gyro_mean"])
    assert sum(frames["pose_valid"]) >= 0.9 * heromode.frames_kept
    assert all((q is None) == (not v) for q, v in zip(frames["pose_quality"], frames["pose_valid"]))
    assert all((s is None) == (not v) for s, v in zip(frames["pose_segment"], frames["pose_valid"]))
    seg = frames["pose_segment"]
    assert all(seg[i] == seg[i + 1] for i, a in enumerate(frames["action_valid"]) if a)
    assert all((a is None) == (not v) for a, v in zip(frames["action"], frames["action_valid"]))
    karma = frames_of(tmp_path / "cat", rows["karma"])
    assert all(v is not None for v in karma["accel_mean"])
    assert min(karma["height"]) == 256 and karma["width"][0] == round(854 * 256 / 480)


def make_bad_inputs(root, sources) -> dict[str, str]:
    """name -> the words its error message must contain; ``sources`` are 3 distinct good videos."""
    bad = root / "bad"
    bad.mkdir(parents=True)
    data = sources[0].read_bytes()
    (bad / "truncated.mp4").write_bytes(data[: len(data) // 2])
    (bad / "garbage.mp4").write_bytes(np.random.default_rng(0).bytes(50_000))
    (bad / "empty.MP4").write_bytes(b"")
    # Distinct bytes each: byte-identical videos would be one recording.
    shutil.copy(sources[0], bad / "badpose.mp4")
    (bad / "badpose.tum").write_text("0.0 1 2 3 0 0 0 1\nthis is not a number\n")
    shutil.copy(sources[1], bad / "nanpose.mp4")
    (bad / "nanpose.tum").write_text("".join(f"{i / 10} nan nan nan nan nan nan nan\n" for i in range(30)))
    shutil.copy(sources[2], bad / "otherpose.mp4")  # a pose file for another time span
    (bad / "otherpose.tum").write_text("".join(f"{100 + i / 10} {i} 0 0 0 0 0 1\n" for i in range(30)))
    import av

    with av.open(str(bad / "novideo.mp4"), "w") as c:  # audio only
        s = c.add_stream("aac", rate=16000)
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
        frame.sample_rate = 16000
        for p in s.encode(frame):
            c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return {"truncated": "truncated.mp4", "garbage": "garbage.mp4", "empty": "empty.MP4",
            "badpose": "badpose.tum", "nanpose": "nanpose.tum", "otherpose": "matches none of the",
            "novideo": "no video stream"}


@pytest.mark.slow
def test_bad_inputs_are_rows_not_crashes(videos, tmp_path):
    root = tmp_path / "videos"
    shutil.copytree(videos / "kitchen", root / "kitchen")
    shutil.copytree(videos / "office", root / "office")
    synth(SynthConfig(out=tmp_path / "sources", recordings=3, seconds=1.0, fps=FPS, env=("src",), seed=99))
    expected = make_bad_inputs(root, sorted((tmp_path / "sources" / "src").glob("*.MP4")))
    summary = ingest(IngestConfig(videos=root, out=tmp_path / "cat", fps=FPS, workers=2))
    assert summary.ok == 2 and len(summary.failed) == len(expected)
    rows = rows_by_name(tmp_path / "cat")
    for name, words in expected.items():
        assert rows[name].status == "error" and words in rows[name].error, rows[name].error
        assert not cat.frames_path(tmp_path / "cat", rows[name].id).exists()
    assert rows["GX010001"].status == rows["GX010002"].status == "ok"
    assert not list((tmp_path / "cat").rglob(f"*{PARTIAL}*"))


def test_damage_mid_stream_keeps_the_good_frames_and_counts_the_lost(videos, tmp_path):
    data = bytearray((videos / "office" / "GX010002.MP4").read_bytes())
    mid = len(data) // 2
    data[mid: mid + 3000] = np.random.default_rng(2).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "damaged.mp4").write_bytes(bytes(data))
    (row,) = ingest(IngestConfig(videos=tmp_path / "v", out=tmp_path / "cat", fps=FPS, workers=1)).rows
    assert row.ok and row.frames_lost >= 1
    assert 15 <= row.frames_kept <= 30 - row.frames_lost
    frames = frames_of(tmp_path / "cat", row)
    assert [round(t * FPS) for t in frames["time"]] == frames["source_index"]  # the survivors keep their place


def test_rerun_skips_done_recordings_and_overwrite_redoes_them(videos, tmp_path):
    config = IngestConfig(videos=videos / "office", out=tmp_path, fps=FPS, size=64, workers=1)
    first = ingest(config)
    again = ingest(config)
    assert first.ok == 1 and again.skipped == 1 and again.rows == ()
    moved = tmp_path / "moved" / "office"
    shutil.copytree(videos / "office", moved)
    after_move = ingest(IngestConfig(videos=moved, out=tmp_path, fps=FPS, size=64, workers=1))
    assert after_move.skipped == 1 and after_move.rows == (), "the id is content-derived: a move is not new work"
    assert [r.source_files for r in cat.read_recordings(tmp_path)] == [(str(moved / "GX010002.MP4"),)]
    redo = ingest(IngestConfig(videos=videos / "office", out=tmp_path, fps=FPS, size=64, workers=1, overwrite=True))
    assert redo.ok == 1 and redo.skipped == 0
    pushed = ingest(IngestConfig(videos=videos / "office", out=tmp_path, fps=FPS, size=64, workers=1, task="push"))
    assert pushed.ok == 1, "a new task tag re-labels the recording"
    assert [r.task for r in cat.read_recordings(tmp_path)] == ["push"]


def test_other_catalog_settings_are_refused_without_overwrite(videos, tmp_path):
    ingest(IngestConfig(videos=videos / "office", out=tmp_path, fps=FPS, size=64, workers=1))
    with pytest.raises(ValueError, match="other settings"):
        ingest(IngestConfig(videos=videos / "office", out=tmp_path, fps=5, size=64, workers=1))
    summary = ingest(IngestConfig(videos=videos / "office", out=tmp_path, fps=5, size=64, workers=1, overwrite=True))
    assert summary.ok == 1 and json.loads((tmp_path / "catalog.json").read_text())["fps"] == 5


def catalog_content(out) -> tuple[list[cat.RecordingRow], dict[str, dict]]:
    rows = cat.read_recordings(out)
    return rows, {r.id: pq.read_table(cat.frames_path(out, r.id)).to_pydict() for r in rows if r.ok}


@pytest.mark.slow
def test_sigkill_at_any_moment_then_rerun_gives_the_uninterrupted_catalog(tmp_path):
    videos = tmp_path / "videos"
    synth(SynthConfig(out=videos, recordings=4, seconds=6.0, fps=FPS, env=("garage", "lounge"), seed=21))
    command = [sys.executable, "-m", "playful.cli", "ingest", str(videos), "--fps", str(FPS), "--size", "96",
               "--workers", "1", "--quiet"]
    start = time.perf_counter()
    subprocess.run(command + ["--out", str(tmp_path / "reference")], check=True, timeout=600)
    full = time.perf_counter() - start
    killed = tmp_path / "killed"
    done = lambda: len(list((killed / cat.STATE_DIR).glob("*.json")))  # noqa: E731
    done_after_kill = []
    # at moments through the run, and (so that some kill lands mid-run on a machine of any speed)
    # just after a recording is written
    for fraction, after_one_more in ((0.3, False), (None, True), (0.6, False), (None, True), (0.9, False)):
        before = done()
        proc = subprocess.Popen(command + ["--out", str(killed)])
        if after_one_more:
            deadline = time.perf_counter() + 5 * full
            while proc.poll() is None and done() == before and time.perf_counter() < deadline:
                time.sleep(0.005)
        else:
            time.sleep(full * fraction)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        done_after_kill.append(done())
    assert any(0 < n < 4 for n in done_after_kill), f"no kill landed mid-run: {done_after_kill}"
    subprocess.run(command + ["--out", str(killed)], check=True, timeout=600)
    assert catalog_content(killed) == catalog_content(tmp_path / "reference")
    assert not list(killed.rglob(f"*{PARTIAL}*"))


@pytest.mark.slow
def test_task_demonstrations_ingest_with_their_task_tag_and_gripper(tmp_path):
    synth(SynthConfig(out=tmp_path / "push", kind="push", recordings=2, seconds=8, fps=FPS, env=("kitchen", "lab")))
    summary = ingest(IngestConfig(videos=tmp_path / "push", out=tmp_path / "cat", fps=FPS, task="push", workers=2))
    assert summary.ok == 2 and not summary.failed
    for row in summary.rows:
        assert row.task == "push" and row.env in ("kitchen", "lab") and row.poses_valid == row.frames_kept
        frames = frames_of(tmp_path / "cat", row)
        folder = tmp_path / "push" / row.env
        truth = np.loadtxt(folder / f"{row.name}.gripper.csv", delimiter=",", skiprows=1)
        assert np.allclose(frames["gripper"], truth[:, 1], atol=1e-6)
        _, T = read_tum(folder / f"{row.name}.tum")
        trans, _ = relative_actions(T)
        assert np.abs(np.array(frames["raw_action"][:-1]) - trans).max() < 1e-6


@pytest.mark.parametrize("content", ["{not json", "[1, 2]"])
def test_a_damaged_catalog_json_is_named_and_overwrite_rebuilds(videos, tmp_path, content):
    (tmp_path / "catalog.json").write_text(content)
    config = IngestConfig(videos=videos / "office", out=tmp_path, fps=FPS, size=64, workers=1)
    with pytest.raises(ValueError, match="catalog.json"):
        ingest(config)
    assert ingest(IngestConfig(videos=videos / "office", out=tmp_path, fps=FPS, size=64, workers=1,
                               overwrite=True)).ok == 1


def child_pids(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_a_killed_main_process_and_a_rerun_completes(tmp_path):
    from playful.ingest.lock import process_alive

    videos = tmp_path / "videos"
    synth(SynthConfig(out=videos, recordings=4, seconds=6.0, fps=FPS, env=("garage", "lounge"), seed=21, workers=1))
    command = [sys.executable, "-m", "playful.cli", "ingest", str(videos), "--fps", str(FPS), "--size", "96",
               "--workers", "2", "--quiet"]
    subprocess.run(command + ["--out", str(tmp_path / "reference")], check=True, timeout=600)
    out = tmp_path / "killed"
    proc = subprocess.Popen(command + ["--out", str(out)])
    try:
        deadline, spools = time.monotonic() + 120, lambda: list((out / cat.FRAMES_DIR).glob("*.jpegs.*"))
        while proc.poll() is None and time.monotonic() < deadline and not spools():
            time.sleep(0.005)  # until a worker is decoding
        workers = child_pids(proc.pid)  # the pool's workers (and multiprocessing's resource tracker)
        spooling = {cat.partial_owner(p) for p in spools()}
        running = proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)  # the main process only
        proc.wait(timeout=60)
    try:
        assert running and spooling and spooling <= set(workers), (spooling, workers)
        gone_by = time.monotonic() + 5
        while any(process_alive(pid) for pid in workers) and time.monotonic() < gone_by:
            time.sleep(0.01)
        assert not any(process_alive(pid) for pid in workers), "orphaned workers"
    finally:
        for pid in filter(process_alive, workers):  # never leave them behind, even when the test fails
            os.kill(pid, signal.SIGKILL)
    subprocess.run(command + ["--out", str(out)], check=True, timeout=600)  # at once
    assert catalog_content(out) == catalog_content(tmp_path / "reference")
    assert not list(out.rglob(f"*{PARTIAL}*"))


def test_a_fixed_file_replaces_its_error_row(videos, tmp_path):
    from playful.shards.inspect import inspect_catalog

    root = tmp_path / "videos" / "office"
    root.mkdir(parents=True)
    good = (videos / "office" / "GX010002.MP4").read_bytes()
    (root / "clip.mp4").write_bytes(good[: len(good) // 3])  # truncated
    (root / "gone.mp4").write_bytes(b"not a video at all")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "other.mp4").write_bytes(b"also not a video")
    out = tmp_path / "cat"
    config = IngestConfig(videos=tmp_path / "videos", out=out, fps=FPS, size=64, poses="none", workers=1)
    assert len(ingest(config).failed) == 2
    assert len(ingest(IngestConfig(videos=elsewhere, out=out, fps=FPS, size=64, poses="none", workers=1)).failed) == 1
    assert len(inspect_catalog(out)["errors"]) == 3
    (root / "clip.mp4").write_bytes(good)  # fixed: new bytes, so a new id
    (root / "gone.mp4").unlink()
    summary = ingest(config)
    assert summary.ok == 1 and not summary.failed
    rows = cat.read_recordings(out)
    assert [(r.name, r.status) for r in rows if r.env == "office"] == [("clip", "ok")]
    errors = inspect_catalog(out)["errors"]
    assert [e["name"] for e in errors] == ["other"], "only the current failure, from the other folder, remains"
    assert len(list((out / cat.STATE_DIR).glob("*.json"))) == 2


def test_a_folder_without_videos_warns_and_exits_1(tmp_path, caplog):
    from typer.testing import CliRunner

    from playful.cli import app

    (tmp_path / "empty" / "sub").mkdir(parents=True)
    (tmp_path / "empty" / "notes.txt").write_text("no video here")
    result = CliRunner().invoke(app, ["ingest", str(tmp_path / "empty"), "--out", str(tmp_path / "cat")])
    words = " ".join(result.output.split())
    assert result.exit_code == 1 and "no videos found" in words and str(tmp_path / "empty") in words
    assert ".mp4" in words and ".mov" in words
    assert not (tmp_path / "cat").exists(), "nothing made for nothing found"
    summary = ingest(IngestConfig(videos=tmp_path / "empty", out=tmp_path / "cat"))
    assert summary.rows == () and summary.skipped == 0 and "no videos found" in caplog.text
