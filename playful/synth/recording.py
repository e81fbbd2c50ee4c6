"""Write one synthetic recording to disk, GoPro style, with its ground truth.

Files of recording number NNNN in ``OUT/<env>/`` (chapter cc = 01, 02, ...):

* ``GXccNNNN.MP4``: video (H.264 or HEVC) plus a gpmd telemetry track
  ("GoPro MET") with ACCL and GYRO at the IMU rate and CORI and GRAV per frame.
  Chapters share one timeline; each chapter's timestamps start at 0, as on a camera.
* ``GX01NNNN.tum``: the true camera trajectory, ``t tx ty tz qx qy qz qw``,
  camera-to-world, OpenCV camera frame, one row per video frame, ``t`` in
  seconds from the start of the recording (all chapters).
* ``GX01NNNN.gripper.csv``: ``t,gripper`` finger opening per frame (0 closed, 1 open).
* ``GX01NNNN.intrinsics.json``: the camera model (OpenCV JSON, see ``Intrinsics``).
* ``GX01NNNN.truth.json``: everything else that is true: seed, env, kind,
  phases, markers, objects, target, conventions, and ``object_positions``: per
  video frame, per object of ``objects``, its centre [x, y, z] in world metres,
  rounded to 5 decimals (10 um) to keep the file small.

Every file is written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from playful import __version__
from playful.geometry import pose_to_tq
from playful.gopro.gpmd_writer import add_gpmd_stream, encode_payloads, mux_payloads
from playful.synth.config import CODECS, SynthConfig
from playful.synth.environments import make_scene
from playful.synth.motion import Episode, make_episode
from playful.synth.render import Renderer
from playful.synth.scene import FrameState, Intrinsics, Scene
from playful.synth.telemetry import DEVICE, episode_series, payload_seconds, shift_series

# A GoPro-like fisheye (k1..k4 of cv2.fisheye); wide but well inside its valid range.
FISHEYE_DIST = (0.05, -0.01, 0.002, 0.0)


@dataclass(frozen=True)
class RecordingPlan:
    """What one worker makes: the seed of recording ``number`` fixes everything in it."""

    number: int
    env: str


@dataclass(frozen=True)
class RecordingResult:
    number: int
    env: str
    kind: str
    frames: int
    seconds: float
    files: tuple[str, ...]
    render_s: float
    encode_s: float


def recording_stem(number: int, chapter: int = 1) -> str:
    """GoPro's new naming: GX + 2-digit chapter + 4-digit recording number."""
    return f"GX{chapter:02d}{number:04d}"


def intrinsics_for(config: SynthConfig) -> Intrinsics:
    w, h = config.size
    if config.fisheye:
        # Equidistant model: r = f * theta, so f follows from the half angle directly.
        f = (w / 2) / np.radians(config.hfov / 2)
        return Intrinsics(w, h, float(f), float(f), (w - 1) / 2, (h - 1) / 2, "fisheye", FISHEYE_DIST)
    return Intrinsics.from_fov(w, h, config.hfov)


def recording_rngs(seed: int, number: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent scene and motion streams, so changing one never shifts the other."""
    scene_seq, motion_seq = np.random.SeedSequence([seed, number]).spawn(2)
    return np.random.default_rng(scene_seq), np.random.default_rng(motion_seq)


def make_recording(plan: RecordingPlan, config: SynthConfig) -> RecordingResult:
    scene_rng, motion_rng = recording_rngs(config.seed, plan.number)
    scene = make_scene(plan.env, config.kind, scene_rng)
    intrinsics = intrinsics_for(config)
    episode = make_episode(scene, config.kind, seconds=config.seconds, fps=float(config.frame_rate),
                           rng=motion_rng, imu_rate=config.imu_rate)
    folder = config.out / plan.env
    folder.mkdir(parents=True, exist_ok=True)
    renderer = Renderer(scene, intrinsics)
    files, render_s, encode_s = [], 0.0, 0.0
    for chapter, (start, stop) in enumerate(chapter_ranges(episode, config.chapter_seconds), 1):
        path = folder / f"{recording_stem(plan.number, chapter)}.MP4"
        r, e = write_chapter(path, renderer, episode, start, stop, config)
        files.append(path.name)
        render_s, encode_s = render_s + r, encode_s + e
    files += write_sidecars(folder, plan, config, scene, intrinsics, episode)
    return RecordingResult(plan.number, plan.env, config.kind, len(episode.times),
                           float(len(episode.times) / config.frame_rate), tuple(files), render_s, encode_s)


def chapter_ranges(episode: Episode, chapter_seconds: float | None) -> list[tuple[int, int]]:
    """Frame index ranges [start, stop) of each chapter."""
    n = len(episode.times)
    if not chapter_seconds:
        return [(0, n)]
    per = max(1, int(round(chapter_seconds * episode.fps)))
    return [(s, min(s + per, n)) for s in range(0, n, per)]


def write_chapter(path: Path, renderer: Renderer, episode: Episode, start: int, stop: int,
                  config: SynthConfig) -> tuple[float, float]:
    """Render frames [start, stop) into one MP4 with its telemetry; returns (render s, encode s)."""
    t0 = episode.times[start]
    duration = (stop - start) / float(config.frame_rate)
    series = shift_series(episode_series(episode), t0, duration)
    payloads = encode_payloads(series, duration=duration, device_name=DEVICE,
                               payload_seconds=payload_seconds(config.frame_rate, config.imu_rate))
    tmp = path.with_name(path.name + ".partial")
    render_s = encode_s = 0.0
    with av.open(str(tmp), "w", format="mp4") as container:
        video = add_video_stream(container, config)
        gpmd = add_gpmd_stream(container)
        for i in range(start, stop):
            t = time.perf_counter()
            rgb = renderer.render(FrameState(episode.T_wc[i], episode.object_poses[i], float(episode.gripper[i])))
            render_s += time.perf_counter() - t
            t = time.perf_counter()
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts = i - start
            container.mux(video.encode(frame))
            encode_s += time.perf_counter() - t
        container.mux(video.encode(None))
        mux_payloads(container, gpmd, payloads)
    tmp.replace(path)
    return render_s, encode_s


# With its default kernels on an AVX-512 CPU, x264 gave a different bitstream for the same
# frames in about one run in three (measured here); with AVX2, SSE2 or no asm, 12 runs in 12
# were identical. SSE2 exists on every x86-64 CPU and costs about 5% of encoding time; other
# CPUs keep x264's own choice.
X264_DETERMINISTIC = {"x264-params": "asm=MMX2,SSE,SSE2"} if platform.machine().lower() in ("x86_64", "amd64") else {}
def add_video_stream(container, config: SynthConfig):
    stream = container.add_stream(CODECS[config.codec], rate=config.frame_rate)
    stream.width, stream.height = config.size
    stream.pix_fmt = "yuv420p"
    stream.thread_count = 1  # parallelism comes from one process per recording
    gop = str(max(1, int(round(config.fps))))
    if config.codec == "h264":
        stream.options = {"preset": "veryfast", "g": gop, "bf": "2", "crf": "20"} | X264_DETERMINISTIC
    else:
        stream.options = {"preset": "ultrafast", "g": gop, "crf": "24",
                          "x265-params": "log-level=error:pools=1:frame-threads=1"}
    return stream


def write_sidecars(folder: Path, plan: RecordingPlan, config: SynthConfig, scene: Scene,
                   intrinsics: Intrinsics, episode: Episode) -> list[str]:
    stem = recording_stem(plan.number)
    t, q = pose_to_tq(episode.T_wc)
    tum = "".join(
        f"{ti:.9f} {p[0]:.10f} {p[1]:.10f} {p[2]:.10f} {r[0]:.12f} {r[1]:.12f} {r[2]:.12f} {r[3]:.12f}\n"
        for ti, p, r in zip(episode.times, t, q))
    gripper = "t,gripper\n" + "".join(f"{ti:.9f},{g:.6f}\n" for ti, g in zip(episode.times, episode.gripper))
    texts = {
        f"{stem}.tum": "# timestamp tx ty tz qx qy qz qw (camera-to-world, OpenCV camera frame)\n" + tum,
        f"{stem}.gripper.csv": gripper,
        f"{stem}.intrinsics.json": intrinsics.to_json() + "\n",
        f"{stem}.truth.json": json.dumps(truth_record(plan, config, scene, episode), indent=2) + "\n",
    }
    for name, text in texts.items():
        write_text_atomic(folder / name, text)
    return list(texts)


def truth_record(plan: RecordingPlan, config: SynthConfig, scene: Scene, episode: Episode) -> dict:
    return {
        "software": f"playful {__version__}",
        "number": plan.number,
        "env": plan.env,
        "kind": config.kind,
        "seed": config.seed,
        "fps": float(config.frame_rate),
        "frames": int(len(episode.times)),
        "imu_rate": config.imu_rate,
        "phases": [[float(s), label] for s, label in episode.phases],
        "markers": [{"name": m.name, "corners": [list(c) for c in m.corners]} for m in scene.markers],
        "objects": [{"name": o.name, "shape": o.shape, "size": list(o.size),
                     "initial_pose": [list(r) for r in o.pose]} for o in scene.objects],
        "object_positions": object_positions(episode),
        "target": None if scene.target is None else {"name": scene.target.name, "size": list(scene.target.size),
                                                       "pose": [list(r) for r in scene.target.pose]},
        "room": list(scene.room),
        "conventions": {
            "world": "z up, metres, floor at z=0",
            "camera": "OpenCV: x right, y down, z forward",
            "pose": "camera-to-world T_wc",
            "quaternion": "qx qy qz qw",
            "time": "seconds from recording start, from presentation timestamps",
        },
    }


def object_positions(episode: Episode) -> list[list[list[float]]]:
    """(frames, objects, 3) world centres as nested lists; 5 decimals keep a long recording's file small."""
    return np.round(episode.object_poses[:, :, :3, 3], 5).tolist()


def write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    tmp.replace(path)
