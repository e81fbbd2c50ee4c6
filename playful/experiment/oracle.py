"""The oracle: the action regressed from the true scene state, the floor no image model can beat.

The synthetic truth says, for every frame, where the camera is (``.tum``), where each
object is (``truth.json``'s ``object_positions``), where the push target is and how open
the gripper is. The state of a sample is those points in the camera frame of that
frame, with their directions, distances and the object-to-target offset, and the
gripper; the regressor is ridge on the state's degree-2 polynomial, trained on the
task's train split, its penalty chosen on val, scored on the test split like every arm.
A regressor this simple may miss some of what the state determines, so its test MSE
is an upper bound on the true floor; the report compares BC against it.
"""

from __future__ import annotations

import json
import tarfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from playful.experiment.ridge import RidgeScores, fit_and_score
from playful.geometry import invert_pose, pose_from_tq
from playful.shards import readers
from playful.shards.format import INDEX_FILE

__all__ = ["oracle", "scene_state"]


@dataclass(frozen=True)
class _Truth:
    times: np.ndarray          # (F,) s from the recording start
    poses: np.ndarray          # (F, 4, 4) camera-to-world
    gripper: np.ndarray        # (F,)
    objects: np.ndarray        # (F, O, 3) world centres
    target: np.ndarray | None  # (3,) world centre


def _load_truth(truth_file: Path) -> _Truth:
    truth = json.loads(truth_file.read_text())
    stem = truth_file.name.removesuffix(".truth.json")
    tum = np.loadtxt(truth_file.with_name(f"{stem}.tum"), ndmin=2)
    grip = np.loadtxt(truth_file.with_name(f"{stem}.gripper.csv"), delimiter=",", skiprows=1, ndmin=2)
    if "object_positions" not in truth:
        raise ValueError(f"{truth_file}: no object_positions; re-make the videos with this playful's play synth")
    target = truth.get("target")
    return _Truth(tum[:, 0], np.stack([pose_from_tq(row[1:4], row[4:8]) for row in tum]), grip[:, 1],
                  np.asarray(truth["object_positions"], np.float64),
                  None if target is None else np.asarray(target["pose"], np.float64)[:3, 3])


def _truth_files(videos: Path, task: str) -> dict[tuple[str, str], Path]:
    """(env, recording name) -> truth.json of the task's recordings (its folder and its -2x folder)."""
    found = {}
    for folder in (videos / task, videos / f"{task}-2x"):
        for path in sorted(folder.rglob("*.truth.json")) if folder.is_dir() else ():
            found[(path.parent.name, path.name.removesuffix(".truth.json"))] = path
    return found


def scene_state(truth: _Truth, time: float) -> np.ndarray:
    """The state at ``time``: each object and the target in the camera frame, with directions and distances,
    the offsets between them, and the gripper."""
    frame = int(np.clip(np.searchsorted(truth.times, time - 1e-6), 0, len(truth.times) - 1))
    world_to_cam = invert_pose(truth.poses[frame])
    points = list(truth.objects[frame]) + ([truth.target] if truth.target is not None else [])
    cam = [world_to_cam[:3, :3] @ p + world_to_cam[:3, 3] for p in points]
    parts = []
    for p in cam:
        parts += [p, p / max(np.linalg.norm(p), 1e-9), [np.linalg.norm(p)]]
    for i in range(len(cam)):
        for j in range(i + 1, len(cam)):
            d = cam[j] - cam[i]
            parts += [d, d / max(np.linalg.norm(d), 1e-9), [np.linalg.norm(d)]]
    parts.append([truth.gripper[min(frame, len(truth.gripper) - 1)]])
    return np.concatenate([np.asarray(p, np.float64) for p in parts])


def _poly2(x: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(x.shape[1])
    return np.concatenate([x, x[:, i] * x[:, j]], axis=1)


def _samples(shards: Path, split: str):
    """(recording name, env, time, action) of every scored sample of ``split``: home frames with a valid action."""
    for url in readers.shard_urls(shards, split):
        with tarfile.open(url) as tar:
            for member in tar:
                if member.name.endswith(".json"):
                    meta = json.load(tar.extractfile(member))
                    if meta["action_valid"] and not meta["is_context"]:
                        yield meta["recording_name"], meta["env"], meta["time"], meta["action"]


def oracle(task_shards: Path, videos: Path) -> RidgeScores:
    """Ridge from the true scene state to the action; ValueError when the videos carry no synthetic truth."""
    task_shards, videos = Path(task_shards), Path(videos)
    tasks = set(pq.read_table(task_shards / INDEX_FILE, columns=["task"]).column("task").to_pylist())
    if len(tasks) != 1:
        raise ValueError(f"{task_shards}: expected the samples of one task, found {sorted(tasks)}")
    task = tasks.pop()
    files = _truth_files(videos, task)
    if not files:
        raise ValueError(f"no synthetic truth (*.truth.json) under {videos / task}")
    cache: dict[tuple[str, str], _Truth] = {}
    data = {}
    for split in ("train", "val", "test"):
        xs, ys = [], []
        for name, env, time, action in _samples(task_shards, split):
            if (env, name) not in files:
                raise ValueError(f"{task_shards}: recording {env}/{name} has no synthetic truth under {videos}")
            if (env, name) not in cache:
                cache[(env, name)] = _load_truth(files[(env, name)])
            xs.append(scene_state(cache[(env, name)], time))
            ys.append(action)
        if not xs:
            raise ValueError(f"{task_shards}: split {split!r} has no sample with a valid action")
        data[split] = (_poly2(np.stack(xs)), np.asarray(ys, np.float64))
    return fit_and_score(data, per_feature=True)
