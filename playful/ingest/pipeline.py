"""One recording through every ingest stage: decode -> poses -> actions -> telemetry -> catalog files.

``ingest_recording`` never raises for bad input: a recording that cannot be read
becomes a row with ``status = "error"`` and a message naming the file and the
problem. Memory stays bounded whatever the video's length: kept JPEGs are
spooled to a temporary file as they are decoded, and the frames table is then
written row group by row group (two passes, because run-max normalisation needs
the whole recording's motion before the first row can be written).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pyarrow as pa

from playful import __version__
from playful.atomic import partial
from playful.geometry import pose_to_tq
from playful.ingest import catalog as cat
from playful.ingest.actions import Actions, compute_actions
from playful.ingest.config import IngestConfig, settings_fingerprint
from playful.ingest.decode import DecodeStats, KeptFrame, VideoInfo, kept_frames, probe
from playful.ingest.discover import Recording
from playful.ingest.frame_telemetry import FrameTelemetry, frame_features, recording_telemetry
from playful.ingest.gripper import gripper_at
from playful.ingest.poses import FramePoses, SidecarPoses, VOPoses, no_poses, poses_for
from playful.ingest.vo_feeder import VOFeeder

log = logging.getLogger(__name__)
Progress = Callable[[int], None]  # called with the number of frames just kept


@dataclass
class Spool:
    """Kept frames' small fields in memory; their JPEG bytes in a temporary file."""

    path: Path
    offsets: list[int] = field(default_factory=lambda: [0])
    index: list[int] = field(default_factory=list)
    source_index: list[int] = field(default_factory=list)
    chapter: list[int] = field(default_factory=list)
    time: list[float] = field(default_factory=list)
    pts: list[int] = field(default_factory=list)
    width: list[int] = field(default_factory=list)
    height: list[int] = field(default_factory=list)

    def add(self, f: KeptFrame, out) -> None:
        out.write(f.jpeg)
        self.offsets.append(self.offsets[-1] + len(f.jpeg))
        for name in ("index", "source_index", "chapter", "time", "pts", "width", "height"):
            getattr(self, name).append(getattr(f, name))

    def __len__(self) -> int:
        return len(self.time)

    def jpegs(self, start: int, stop: int, src) -> list[bytes]:
        src.seek(self.offsets[start])
        blob = src.read(self.offsets[stop] - self.offsets[start])
        base = self.offsets[start]
        return [blob[a - base:b - base] for a, b in zip(self.offsets[start:stop], self.offsets[start + 1:stop + 1])]


def base_row(rec: Recording, config: IngestConfig) -> cat.RecordingRow:
    """The row of a recording that got no further than its discovery: status error, no error yet."""
    settings = config.recording_settings(rec.env, rec.task)
    return cat.RecordingRow(id=rec.id, name=rec.name, source_files=tuple(str(p) for p in rec.paths), env=rec.env,
                            task=rec.task, status="error", settings=json_settings(settings),
                            software_version=__version__, action_norm=config.action_norm)


def json_settings(settings: dict) -> str:
    return json.dumps(settings | {"fingerprint": settings_fingerprint(settings)}, sort_keys=True)


def ingest_recording(rec: Recording, config: IngestConfig, progress: Progress | None = None) -> cat.RecordingRow:
    """Write ``frames/<id>.parquet`` and ``state/<id>.json``; return the recording's row."""
    row = base_row(rec, config)
    spool = Spool(partial(cat.frames_path(config.out, rec.id).with_suffix(".jpegs")))
    feeder = None
    try:
        info = probe(rec.paths)
        row = replace(row, **info_columns(info))
        poses_source = poses_for(config.poses, rec.paths)  # validates a sidecar before decoding
        joined = recording_telemetry(rec.paths, info.chapter_offsets) if info.has_gpmd else None
        feeder = VOFeeder.create(rec, info, config, joined) if isinstance(poses_source, VOPoses) else None
        stats = decode_to_spool(rec, info, config, spool, progress, feeder)
        row = replace(row, frames_lost=stats.lost)
        if not len(spool):
            raise ValueError(f"{rec.paths[0]}: no frame could be decoded ({'; '.join(stats.errors[:3])})")
        times = np.asarray(spool.time)
        if feeder is not None:
            poses = feeder.poses(times)
            if poses.warning is not None:  # the recording stays; its summary row says why to doubt it
                log.warning("%s", poses.warning)
                row = replace(row, warnings=(poses.warning,))
        elif poses_source is not None:
            poses = poses_source.at(times=times, source_indices=np.asarray(spool.source_index))
        else:
            poses = no_poses(len(times))
        if isinstance(poses_source, SidecarPoses) and not poses.valid.any():
            raise ValueError(f"{poses_source.source.path}: the pose file matches none of the {len(times)} kept "
                             f"frames (video {times[0]:.2f}-{times[-1]:.2f} s); is it for another video?")
        actions = compute_actions(poses.T_wc, poses.valid, norm=config.action_norm, segment=poses.segment)
        tele = frame_features(joined, times) if joined is not None else None
        gripper = gripper_at(rec.paths, times)
        write_table(config.out, rec.id, spool, poses, actions, tele, gripper)
        row = replace(row, status="ok", pose_source=poses.source, action_scale=float(actions.scale),
                      frames_kept=len(spool), poses_valid=int(poses.valid.sum()), telemetry=tele is not None,
                      camera_model=tele.camera_model if tele is not None else None)
    except Exception as err:  # noqa: BLE001 - any failure of one recording becomes its error row
        log.debug("recording %s failed", rec.name, exc_info=True)
        message = str(err)
        row = replace(row, status="error",
                      error=message if str(rec.paths[0]) in message else f"{rec.paths[0]}: {message}")
        cat.frames_path(config.out, rec.id).unlink(missing_ok=True)
    finally:
        if feeder is not None:
            feeder.close()
        spool.path.unlink(missing_ok=True)
    cat.write_state(config.out, row)
    return row


def info_columns(info: VideoInfo) -> dict:
    return {"duration": info.duration, "fps": info.fps, "width": info.width, "height": info.height,
            "codec": info.codec, "bit_depth": info.bit_depth, "rotation": info.rotation, "telemetry": info.has_gpmd}


def decode_to_spool(rec: Recording, info: VideoInfo, config: IngestConfig, spool: Spool,
                    progress: Progress | None, feeder: VOFeeder | None = None) -> DecodeStats:
    stats = DecodeStats()
    spool.path.parent.mkdir(parents=True, exist_ok=True)
    with open(spool.path, "wb") as out:
        pending = 0
        for frame in kept_frames(rec.paths, fps=config.fps, size=config.size, jpeg_quality=config.jpeg_quality,
                                 stats=stats, skip_nonref=config.skip_nonref, info=info,
                                 threads=config.decode_threads, tracker=feeder,
                                 track_fps=None if feeder is None else feeder.track_fps):
            spool.add(frame, out)
            pending += 1
            if progress is not None and pending >= 16:
                progress(pending)
                pending = 0
        if progress is not None and pending:
            progress(pending)
    return stats


def write_table(catalog: Path, recording_id: str, spool: Spool, poses: FramePoses, actions: Actions,
                tele: FrameTelemetry | None, gripper: np.ndarray | None) -> None:
    columns = per_frame_columns(spool, poses, actions, tele, gripper)
    with open(spool.path, "rb") as src:
        batches = table_batches(recording_id, spool, columns, src)
        cat.write_frames(cat.frames_path(catalog, recording_id), batches)


def per_frame_columns(spool: Spool, poses: FramePoses, actions: Actions, tele: FrameTelemetry | None,
                      gripper: np.ndarray | None) -> dict[str, object]:
    """Every column but the JPEGs, whole-recording arrays (small: no pixels)."""
    t, q = pose_to_tq(poses.T_wc)
    n = len(spool)
    cols: dict[str, object] = {
        "frame_index": np.asarray(spool.index, np.int32), "source_index": np.asarray(spool.source_index, np.int64),
        "chapter": np.asarray(spool.chapter, np.int16), "time": np.asarray(spool.time, np.float64),
        "source_pts": np.asarray(spool.pts, np.int64), "width": np.asarray(spool.width, np.int32),
        "height": np.asarray(spool.height, np.int32),
        "pose": masked_rows(np.concatenate([t, q], axis=1), poses.valid), "pose_valid": poses.valid.astype(bool),
        "action": masked_rows(actions.action, actions.valid),
        "raw_action": masked_rows(actions.raw_action, actions.valid),
        "rot_delta": masked_rows(actions.rot_delta, actions.valid), "action_valid": actions.valid.astype(bool),
        "gripper": None if gripper is None else [None if np.isnan(g) else float(g) for g in gripper],
        "pose_quality": None if poses.quality is None
        else [None if not np.isfinite(v) else float(v) for v in poses.quality],
        "pose_segment": None if poses.segment is None
        else [int(s) if ok else None for s, ok in zip(poses.segment, poses.valid)],
    }
    for name in ("imu_orientation", "gravity", "gyro_mean", "gyro_std", "accel_mean", "accel_std"):
        values = None if tele is None else getattr(tele, name)
        cols[name] = None if values is None else masked_rows(values, np.isfinite(values).all(axis=1))
    cols["imu_samples"] = None if tele is None else np.asarray(tele.imu_samples, np.int32)
    assert all(v is None or len(v) == n for v in cols.values()), "per-frame columns must align"
    return cols


def masked_rows(values: np.ndarray, valid: np.ndarray) -> list:
    """(N, k) floats -> list of rows, None where not valid (so Parquet stores a null, never a NaN pose)."""
    return [row if ok else None for row, ok in zip(np.asarray(values, np.float64).tolist(), valid)]


def table_batches(recording_id: str, spool: Spool, cols: dict, src) -> Iterator[pa.RecordBatch]:
    n = len(spool)
    for start in range(0, n, cat.ROW_GROUP):
        stop = min(start + cat.ROW_GROUP, n)
        data = {"recording_id": [recording_id] * (stop - start), "jpeg": spool.jpegs(start, stop, src)}
        for name, values in cols.items():
            data[name] = [None] * (stop - start) if values is None else values[start:stop]
        arrays = [pa.array(data[f.name], type=f.type) for f in cat.FRAME_SCHEMA]
        yield pa.RecordBatch.from_arrays(arrays, schema=cat.FRAME_SCHEMA)
