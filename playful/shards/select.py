"""Which frames go into a shard set: splits by recording, and nested fractions of train.

Rules (the manifest records the options, so these make a shard set reproducible):

* Only catalog rows with ``status == "ok"``, ``task == config.task`` and
  ``frames_kept > 0`` take part.
* **Splits are by recording**, never by frame, so neighbouring frames never
  straddle train and test. Each recording draws ``u = hash(seed, id)`` in [0, 1):
  ``u < test`` -> test, ``u < test + val`` -> val, else train. The hash, not the
  sorted order, decides, so adding recordings to a catalog leaves the split of
  the others unchanged. With ``test_envs`` every recording of those envs is
  test and the rest split val/train the same way.
* **Fallback** for small catalogs: a split that was asked for (train always,
  val if ``val > 0``, test if ``test > 0``) but drew no recording takes one from
  the largest split that can spare one, in priority train, val, test. The
  boundaries between the splits move along the sorted ``u``, so the recordings
  that move are those nearest the boundary. With at least as many recordings
  as splits asked for, every one of them is non-empty.
* **Fractions of train** are taken by contiguous segments of
  ``segment_frames`` kept frames (``segment_bounds``). Each segment's priority is
  ``hash(seed, id, start)``; segments are taken in that order until they hold
  ``fraction`` of the train frames. The order does not depend on the fraction,
  so for one seed the 1% set is inside the 10% set, and so on up to 100%.
* val and test are always whole: one segment per recording.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence

from playful.ingest.catalog import RecordingRow

from .config import ShardConfig
from .format import SPLITS, Segment

log = logging.getLogger(__name__)

_SCALE = float(1 << 64)  # u = first 8 bytes of a sha256 / 2**64, in [0, 1)


def _unit_hash(*parts: object) -> float:
    """A deterministic number in [0, 1) from the parts; the same on every machine and Python."""
    digest = hashlib.sha256(":".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "big") / _SCALE


def _recording_order(row: RecordingRow) -> tuple:
    # The catalog's own order (write_recordings), so shards follow recordings.parquet.
    return (row.env, row.name, row.id)


def eligible_recordings(recordings: Sequence[RecordingRow], task: str) -> list[RecordingRow]:
    """The rows that take part, in recording order; ValueError naming the tasks there are."""
    rows = [r for r in recordings if r.ok and r.task == task and (r.frames_kept or 0) > 0]
    if not rows:
        usable: dict[str, int] = {}
        for r in recordings:
            ok = r.ok and (r.frames_kept or 0) > 0
            usable[r.task] = usable.get(r.task, 0) + int(ok)
        tasks = sorted(usable, key=str)
        found = ", ".join(f"{t} ({usable[t]} usable)" for t in tasks) or "none"
        raise ValueError(f"--task {task!r}: no recording with status ok and frames_kept > 0; "
                         f"tasks in the catalog: {found}")
    return sorted(rows, key=_recording_order)


def _fill_empty_splits(counts: dict[str, int], wanted: Sequence[str]) -> dict[str, int]:
    """Give each wanted split at least one recording where the others can spare one.

    A split with one recording can spare it only to a split of higher priority
    (``wanted`` is in priority order), so train is never emptied for val.
    """
    counts = dict(counts)
    for rank, split in enumerate(wanted):
        if counts[split]:
            continue
        lower = set(wanted[rank + 1:]) | (set(SPLITS) - set(wanted))
        donors = [s for s in SPLITS
                  if s != split and (counts[s] > 1 or (counts[s] == 1 and s in lower))]
        if donors:
            donor = max(donors, key=lambda s: (counts[s], s in lower))
            counts[donor] -= 1
            counts[split] += 1
    return counts


def _split_by_hash(ids: Sequence[str], *, val: float, test: float, seed: int) -> dict[str, str]:
    """test | val | train as three blocks of the ids sorted by their hash, sizes set by u."""
    u = {i: _unit_hash("split", seed, i) for i in ids}
    counts = {"test": sum(x < test for x in u.values()),
              "val": sum(test <= x < test + val for x in u.values())}
    counts["train"] = len(ids) - counts["test"] - counts["val"]
    wanted = ["train"] + (["val"] if val > 0 else []) + (["test"] if test > 0 else [])
    counts = _fill_empty_splits(counts, wanted)
    order = sorted(ids, key=lambda i: (u[i], i))
    n_test, n_val = counts["test"], counts["val"]
    return {i: ("test" if k < n_test else "val" if k < n_test + n_val else "train")
            for k, i in enumerate(order)}


def assign_splits(recordings: Sequence[RecordingRow], *, val: float, test: float,
                  test_envs: Sequence[str], seed: int) -> dict[str, str]:
    """Recording id -> "train" | "val" | "test" (see the module docstring for the rules)."""
    if not (0 <= val < 1 and 0 <= test < 1 and val + test < 1):
        raise ValueError(f"val {val} and test {test} must be in [0, 1) and sum below 1")
    if test_envs and test:
        raise ValueError(f"give either test={test} or test_envs={list(test_envs)}, not both")
    ids = [r.id for r in recordings]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"recording ids must be unique; repeated: {', '.join(dup)}")
    envs = {r.env for r in recordings}
    unknown = [e for e in test_envs if e not in envs]
    if unknown:
        raise ValueError(f"--test-envs {', '.join(unknown)} not among the recordings' envs; "
                         f"envs: {', '.join(sorted(envs)) or 'none'}")
    held_out = set(test_envs)
    splits = {r.id: "test" for r in recordings if r.env in held_out}
    rest = [i for i in ids if i not in splits]
    splits.update(_split_by_hash(rest, val=val, test=0.0 if test_envs else test, seed=seed))
    return splits


def segment_bounds(frames: int, segment_frames: int) -> list[tuple[int, int]]:
    """[start, stop) pieces of ``segment_frames`` covering range(frames), in order.

    A tail shorter than half a segment joins the previous segment, so no segment
    is a sliver that holds almost no (t, t + offset) pair: every segment has
    between ``segment_frames // 2`` and ``1.5 * segment_frames`` frames, except
    a recording shorter than half a segment, which is one segment.
    """
    if frames < 0 or segment_frames < 1:
        raise ValueError(f"need frames >= 0 and segment_frames >= 1, got {frames} and {segment_frames}")
    bounds = [(a, min(a + segment_frames, frames)) for a in range(0, frames, segment_frames)]
    if len(bounds) > 1 and 2 * (bounds[-1][1] - bounds[-1][0]) < segment_frames:
        tail = bounds.pop()
        bounds[-1] = (bounds[-1][0], tail[1])
    return bounds


def _merge_adjacent(segments: list[Segment]) -> list[Segment]:
    """Join touching segments of one recording, so pairs can span the join; input sorted."""
    merged: list[Segment] = []
    for s in segments:
        last = merged[-1] if merged else None
        if last and last.recording == s.recording and last.stop == s.start:
            merged[-1] = Segment(s.recording, s.split, last.start, s.stop)
        else:
            merged.append(s)
    return merged


def _train_fraction(rows: Sequence[RecordingRow], config: ShardConfig) -> list[Segment]:
    """Segments of train taken in hash-priority order until they hold ``fraction`` of its frames."""
    pieces = [(_unit_hash("segment", config.seed, r.id, a), r.id, a, b)
              for r in rows for a, b in segment_bounds(int(r.frames_kept), config.segment_frames)]
    pieces.sort()  # ties (never in practice) break by id and start, still deterministic
    target = config.fraction * sum(b - a for _, _, a, b in pieces)
    taken, frames = [], 0
    for _, rid, a, b in pieces:
        if taken and frames >= target:
            break
        taken.append((rid, a, b))
        frames += b - a
    return [Segment(rid, "train", a, b) for rid, a, b in taken]


def select_segments(recordings: Sequence[RecordingRow], config: ShardConfig) -> list[Segment]:
    """The frames of the shard set as Segments, ordered by split, recording (env, name, id), start.

    Adjacent selected segments of one recording are merged. Raises ValueError
    when no recording has the task, or when no recording is left for train.
    """
    rows = eligible_recordings(recordings, config.task)
    splits = assign_splits(rows, val=config.val, test=config.test,
                           test_envs=config.test_envs, seed=config.seed)
    train = [r for r in rows if splits[r.id] == "train"]
    if not train:
        raise ValueError(f"no recording of task {config.task!r} is left for train "
                         f"(--test-envs {', '.join(config.test_envs) or '-'}); "
                         f"leave at least one env out of --test-envs")
    segments = _train_fraction(train, config)
    segments += [Segment(r.id, splits[r.id], 0, int(r.frames_kept)) for r in rows if splits[r.id] != "train"]
    rank = {r.id: k for k, r in enumerate(rows)}  # rows are in recording order
    segments.sort(key=lambda s: (SPLITS.index(s.split), rank[s.recording], s.start))
    segments = _merge_adjacent(segments)
    log.info("selected %s", ", ".join(
        f"{sp}: {sum(len(s) for s in segments if s.split == sp)} frames" for sp in SPLITS))
    return segments
