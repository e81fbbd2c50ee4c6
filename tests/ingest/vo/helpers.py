"""Builders the VO tests share: ingests with ``--poses vo`` and their accuracy, odometries fed whole
recordings, and exact synthetic correspondences (no images: fast)."""

from __future__ import annotations

import cv2
import numpy as np
import pyarrow.parquet as pq

from playful.geometry import pose_from_tq
from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.calibration import approximate_camera
from playful.ingest.poses import poses_at
from playful.ingest.trajectories import read_trajectory
from playful.ingest.vo import ImuAidedOdometry, VisualOnlyOdometry, VOOptions, VOTuning, make_odometry
from playful.ingest.vo.frames import Observation
from playful.ingest.vo.metrics import pose_metrics


def ingest_vo(video, out, **options):
    """(summary row, frames table as a dict) of a single-worker ``--poses vo`` ingest of ``video``."""
    summary = ingest(IngestConfig(videos=video, out=out, fps=5, size=64, poses="vo", workers=1, **options))
    (row,) = summary.rows
    assert row.status == "ok", row.error
    return row, pq.read_table(cat.frames_path(out, row.id)).to_pydict()


def metrics_of(video, frames) -> dict:
    """``pose_metrics`` of an ingest's kept frames against the recording's true trajectory."""
    T = np.tile(np.eye(4), (len(frames["time"]), 1, 1))
    valid = np.array(frames["pose_valid"])
    for i, p in enumerate(frames["pose"]):
        if p is not None:
            T[i] = pose_from_tq(np.array(p[:3]), np.array(p[3:]))
    truth = poses_at(read_trajectory(video.with_suffix(".tum"), "tum"), times=np.array(frames["time"]),
                     source_indices=np.array(frames["source_index"]))
    segment = np.array([-1 if s is None else s for s in frames["pose_segment"]])
    return pose_metrics(T, valid, truth.T_wc, truth.valid, segment=segment)


def run(long_walk, imu: bool, each=None, tuning: VOTuning = VOTuning(), threaded: bool = True):
    """An odometry fed every frame of ``long_walk`` (``each(vo)`` after each), not finished."""
    cam, frames, rotation = long_walk
    options = VOOptions(use_imu=imu, tuning=tuning)
    vo = ImuAidedOdometry(cam, options, rotation) if imu else VisualOnlyOdometry(cam, options, threaded=threaded)
    for gray, t in frames:
        vo.add(gray, t)
        if each is not None:
            each(vo)
    return vo


def scene_vo(imu: bool):
    """An odometry for exact correspondences: a 320x240 camera, no mask; with IMU, rotations that never turn."""
    return make_odometry(approximate_camera(320, 240), VOOptions(mask=None, use_imu=imu),
                         (lambda t: np.eye(3)) if imu else None)


def see(vo, t: float, C: np.ndarray, ids, X: np.ndarray, imu: bool, R: np.ndarray = np.eye(3)) -> None:
    """One frame seeing points ``X`` (track ids ``ids``) from centre ``C`` turned by ``R`` (camera-to-world;
    with IMU, the rotation it reports)."""
    Y = (X - C) @ R
    vo.add_observation(Observation(float(t), np.asarray(ids, np.int64), Y[:, :2] / Y[:, 2:3], None,
                                   R if imu else None))


def step_errors(vo, Cs):
    """(valid, direction error deg, length) of each step of the odometry's frames against centres ``Cs``."""
    est = np.array([f.C if f.valid else np.full(3, np.nan) for f in vo.frames])
    valid = np.array([f.valid for f in vo.frames])
    a, b = np.diff(est, axis=0), np.diff(np.asarray(Cs), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return valid, np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=-1.0), -1, 1))), np.linalg.norm(a, axis=1)


def textured(rng, w: int = 320, h: int = 240) -> np.ndarray:
    """A (2h, 2w) uint8 image of blurred blocks: corners everywhere."""
    img = (rng.random((h // 4, w // 4)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(img, (w * 2, h * 2), interpolation=cv2.INTER_NEAREST), (5, 5), 0)
