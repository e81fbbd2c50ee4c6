"""A written synthetic recording: its files, its telemetry against the truth, chapters, determinism."""

from __future__ import annotations

import json

import av
import numpy as np
import pytest

from playful.geometry import (
    matrix_to_rotvec,
    quat_to_matrix,
    rotvec_to_matrix,
)
from playful.gopro.camera_axes import (
    cori_to_world_from_camera,
    grav_to_opencv,
    imu_to_opencv,
)
from playful.gopro.telemetry import read_telemetry
from playful.synth import SynthConfig, synth
from playful.synth.environments import make_scene
from playful.synth.motion import make_episode
from playful.synth.recording import recording_rngs
from playful.synth.scene import Intrinsics
from tests.helpers import read_tum
from tests.synth.helpers import find_black_square, project

FPS = 10


def decoded_frames(path) -> tuple[list[np.ndarray], np.ndarray]:
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        frames = list(c.decode(stream))
        times = np.array([float(f.pts * stream.time_base) for f in frames])
        return [f.to_ndarray(format="rgb24") for f in frames], times


def angle_deg(R: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(matrix_to_rotvec(R), axis=-1))


@pytest.fixture(scope="module")
def play_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    config = SynthConfig(out=out, kind="play", recordings=1, seconds=4.0, fps=FPS, env=("kitchen",), seed=3)
    summary = synth(config)
    return config, summary, out / "kitchen"


def test_files_frames_and_times(play_run):
    config, summary, folder = play_run
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["GX010001.MP4", "GX010001.gripper.csv", "GX010001.intrinsics.json",
                     "GX010001.truth.json", "GX010001.tum"]
    frames, times = decoded_frames(folder / "GX010001.MP4")
    tum_t, _ = read_tum(folder / "GX010001.tum")
    assert len(frames) == len(tum_t) == 4 * FPS == summary.frames
    assert np.allclose(times, np.arange(40) / FPS) and np.allclose(tum_t, times)
    assert frames[0].shape == (240, 320, 3)
    intr = json.loads((folder / "GX010001.intrinsics.json").read_text())
    assert (intr["width"], intr["height"], intr["model"]) == (320, 240, "pinhole")
    manifest = json.loads((config.out / "synth.json").read_text())
    assert manifest["config"] == config.to_json_dict() and manifest["frames"] == 40


def test_tum_is_the_episode_that_the_seed_makes(play_run):
    config, _, folder = play_run
    scene_rng, motion_rng = recording_rngs(config.seed, 1)
    episode = make_episode(make_scene("kitchen", "play", scene_rng), "play", seconds=4.0, fps=FPS, rng=motion_rng)
    _, T = read_tum(folder / "GX010001.tum")
    assert np.abs(T - episode.T_wc).max() < 1e-9


def read_intrinsics(path) -> Intrinsics:
    d = json.loads(path.read_text())
    return Intrinsics(d["width"], d["height"], d["fx"], d["fy"], d["cx"], d["cy"], d["model"], tuple(d["dist"]))


def visible_markers(markers, T_wc, intr, min_side=20.0):
    """Markers whose corners all project well inside the image, above the grabber, and big enough to measure."""
    for m in markers:
        corners = np.array(m["corners"])
        depth = (np.linalg.inv(T_wc) @ np.c_[corners, np.ones(4)].T)[2]
        if (depth < 0.3).any():
            continue
        uv = project(corners, T_wc, intr)
        side = np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1).min()
        inside = (uv[:, 0] > 10).all() and (uv[:, 0] < intr.width - 10).all() and (uv[:, 1] > 10).all()
        if inside and (uv[:, 1] < 0.6 * intr.height).all() and side >= min_side:
            yield uv


@pytest.mark.slow
def test_marker_corners_in_the_video_are_where_the_written_truth_puts_them(tmp_path):
    """Decoded pixels vs the TUM pose, intrinsics JSON and marker corners on disk: all within 1 px."""
    synth(SynthConfig(out=tmp_path, recordings=1, seconds=10, fps=FPS, env=("kitchen",), seed=1))
    folder = tmp_path / "kitchen"
    frames, _ = decoded_frames(folder / "GX010001.MP4")
    _, T = read_tum(folder / "GX010001.tum")
    intr = read_intrinsics(folder / "GX010001.intrinsics.json")
    markers = json.loads((folder / "GX010001.truth.json").read_text())["markers"]
    errors = []
    for rgb, T_wc in zip(frames, T):
        for uv in visible_markers(markers, T_wc, intr):
            found, _ = find_black_square(rgb, uv)
            errors.append(np.linalg.norm(found[:, None] - uv[None], axis=2).min(axis=0).max())
    assert len(errors) >= 10, "the recording should look at its wall markers"
    assert max(errors) < 1.0, f"corner errors up to {max(errors):.2f} px"


def test_gyro_integrates_to_the_tum_rotations(play_run):
    _, _, folder = play_run
    tele = read_telemetry(folder / "GX010001.MP4")
    gyro = tele.series["GYRO"]
    assert len(gyro.times) == 4 * 200
    assert np.allclose(gyro.times, np.arange(800) / 200, atol=1e-6)
    w = imu_to_opencv(gyro.values)  # (M, 3) rad/s, camera frame
    _, T = read_tum(folder / "GX010001.tum")
    R = T[:, :3, :3]
    errors = []
    for i in range(len(T) - 1):
        R_int = np.eye(3)
        for k in range(i * 20, (i + 1) * 20):  # trapezoid over the 20 samples of one frame step
            w_mid = 0.5 * (w[k] + w[min(k + 1, len(w) - 1)])
            R_int = R_int @ rotvec_to_matrix(w_mid / 200)
        errors.append(angle_deg(R_int.T @ (R[i].T @ R[i + 1])))
    steps = angle_deg(R[:-1].transpose(0, 2, 1) @ R[1:])
    assert steps.max() > 1.0, "the camera should turn in a play recording"
    assert max(errors[:-1]) < 0.1  # the last step lacks its closing sample


def test_cori_and_grav_match_the_tum_orientation(play_run):
    _, _, folder = play_run
    tele = read_telemetry(folder / "GX010001.MP4")
    _, T = read_tum(folder / "GX010001.tum")
    R = T[:, :3, :3]
    cori = quat_to_matrix(cori_to_world_from_camera(tele.series["CORI"].values))  # R_c0_ci
    assert len(cori) == len(R)
    assert angle_deg(np.swapaxes(cori, 1, 2) @ (R[0].T @ R)).max() < 0.02
    grav = grav_to_opencv(tele.series["GRAV"].values)
    assert np.abs(grav - np.einsum("nji,j->ni", R, [0, 0, -1.0])).max() < 1e-3


def test_accelerometer_is_the_true_specific_force(play_run):
    config, _, folder = play_run
    scene_rng, motion_rng = recording_rngs(config.seed, 1)
    episode = make_episode(make_scene("kitchen", "play", scene_rng), "play", seconds=4.0, fps=FPS, rng=motion_rng)
    accl = imu_to_opencv(read_telemetry(folder / "GX010001.MP4").series["ACCL"].values)
    assert np.abs(accl - episode.accel).max() < 0.5 / 418 + 1e-9  # half a SCAL step


def test_reference_parser_reads_the_synthetic_track(play_run, ref_extract):
    _, _, folder = play_run
    path = folder / "GX010001.MP4"
    ours = read_telemetry(path).series
    for fourcc in ("ACCL", "GYRO", "CORI", "GRAV"):
        values, times = ref_extract(path, fourcc)
        assert np.allclose(values, ours[fourcc].values, atol=1e-4), fourcc
        assert np.allclose(times, ours[fourcc].times, atol=1e-6), fourcc


def test_chapters_share_one_timeline(tmp_path):
    config = SynthConfig(out=tmp_path, recordings=1, seconds=2.5, fps=FPS, env=("office",), chapter_seconds=1.0)
    synth(config)
    folder = tmp_path / "office"
    chapters = sorted(folder.glob("GX0*0001.MP4"))
    assert [p.name for p in chapters] == ["GX010001.MP4", "GX020001.MP4", "GX030001.MP4"]
    counts = [len(decoded_frames(p)[0]) for p in chapters]
    assert counts == [10, 10, 5]
    tum_t, T = read_tum(folder / "GX010001.tum")
    assert len(tum_t) == 25 and np.allclose(tum_t, np.arange(25) / FPS)
    second = read_telemetry(chapters[1])
    assert len(second.series["GYRO"].times) == 200
    assert np.isclose(second.series["CORI"].times[0], 0.0, atol=1e-6)  # each chapter restarts at 0
    cori = quat_to_matrix(cori_to_world_from_camera(second.series["CORI"].values[0]))
    assert angle_deg(cori.T @ (T[0, :3, :3].T @ T[10, :3, :3])) < 0.02  # orientation since capture start


@pytest.mark.slow
def test_same_seed_same_bytes_other_seed_other_world(tmp_path):
    def run(name, seed):
        synth(SynthConfig(out=tmp_path / name, recordings=2, seconds=1.0, env=("garage", "lab"), seed=seed))
        return {p.relative_to(tmp_path / name): p.read_bytes()
                for p in sorted((tmp_path / name).rglob("GX*"))}

    a, b, c = run("a", 5), run("b", 5), run("c", 6)
    assert a.keys() == b.keys() and len(a) == 10
    differing = [str(k) for k in a if a[k] != b[k]]
    assert not differing, f"same seed must give byte-identical files; these differ: {differing}"
    tum = [k for k in a if k.suffix == ".tum"]
    assert all(a[k] != c[k] for k in tum)


@pytest.mark.slow
@pytest.mark.parametrize("kind, codec, fisheye", [("push", "hevc", False), ("stack", "h264", True)])
def test_task_kinds_codecs_and_fisheye(tmp_path, kind, codec, fisheye):
    synth(SynthConfig(out=tmp_path, kind=kind, recordings=1, seconds=8, fps=FPS, codec=codec,
                      fisheye=fisheye, hfov=150 if fisheye else 90, env=("kitchen",)))
    folder = tmp_path / "kitchen"
    with av.open(str(folder / "GX010001.MP4")) as c:
        assert c.streams.video[0].codec_context.name == ("hevc" if codec == "hevc" else "h264")
        n = sum(1 for _ in c.decode(video=0))
    grip = np.loadtxt(folder / "GX010001.gripper.csv", delimiter=",", skiprows=1)
    assert len(grip) == n and np.all((grip[:, 1] >= 0) & (grip[:, 1] <= 1))
    truth = json.loads((folder / "GX010001.truth.json").read_text())
    assert truth["kind"] == kind and len(truth["objects"]) == (1 if kind == "push" else 2)
    assert (truth["target"] is not None) == (kind == "push")
    positions = np.array(truth["object_positions"])  # (frames, objects, 3) world metres
    assert positions.shape == (n, len(truth["objects"]), 3) and truth["frames"] == n
    initial = np.array([np.array(o["initial_pose"])[:3, 3] for o in truth["objects"]])
    assert np.allclose(positions[0], initial, atol=1e-5)
    if kind == "push":
        target = np.array(truth["target"]["pose"])[:3, 3]
        start, end = (np.linalg.norm((positions[i, 0] - target)[:2]) for i in (0, -1))
        assert end < start - 0.05, f"the pushed object should end nearer the target: {start:.3f} -> {end:.3f} m"
    if kind == "stack":
        assert grip[:, 1].min() < 0.5 and grip[:, 1].max() > 0.9  # it closes on the object and lets go
    intr = json.loads((folder / "GX010001.intrinsics.json").read_text())
    assert intr["model"] == ("fisheye" if fisheye else "pinhole")
    # A demonstration lasts what its task needs, rarely whole seconds; the IMU still covers every frame.
    gyro = read_telemetry(folder / "GX010001.MP4").series["GYRO"]
    assert len(gyro.times) == n * 200 // FPS and np.allclose(gyro.times, np.arange(len(gyro.times)) / 200, atol=1e-6)


@pytest.mark.slow
def test_ntsc_frame_rate_keeps_frame_and_whole_payload_times_exact(tmp_path):
    synth(SynthConfig(out=tmp_path, recordings=1, seconds=6.0, fps=30000 / 1001, env=("lab",)))
    path = tmp_path / "lab" / "GX010001.MP4"
    _, times = decoded_frames(path)
    assert len(times) == 180 and np.allclose(times, np.arange(180) * 1001 / 30000)
    series = read_telemetry(path).series
    assert np.allclose(series["CORI"].times, times, atol=1e-6)
    gyro_error = np.abs(series["GYRO"].times - np.arange(len(series["GYRO"].times)) / 200)
    assert gyro_error[:1001].max() < 1e-6  # the first payload holds 5.005 s: 150 frames, 1001 samples
    # The last, partial payload (1.001 s, 201 samples) cannot hold a whole number of both, and GPMF
    # spreads a payload's samples evenly over its span: less than a sample period off, as on a camera.
    assert gyro_error.max() < 1 / 200


def test_refuses_to_mix_runs_without_overwrite(tmp_path):
    synth(SynthConfig(out=tmp_path, recordings=1, seconds=0.5))
    with pytest.raises(ValueError, match="other options"):
        synth(SynthConfig(out=tmp_path, recordings=1, seconds=0.6))
    synth(SynthConfig(out=tmp_path, recordings=1, seconds=0.6, overwrite=True))
    assert not list(tmp_path.rglob("*.partial"))
