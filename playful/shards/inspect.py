"""``play inspect``: what a catalog or a shard set holds, as a plain dict (and text).

A folder with ``recordings.parquet`` is a catalog; one with ``manifest.json`` is a
shard set. Only metadata columns are read: no JPEG is decoded.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from playful.ingest import catalog as cat
from playful.shards import format as fmt


def inspect_path(path: Path) -> dict:
    path = Path(path)
    if (path / cat.RECORDINGS_FILE).is_file():
        return inspect_catalog(path)
    if (path / fmt.MANIFEST_FILE).is_file():
        return inspect_shards(path)
    raise ValueError(f"{path} is neither a catalog (no {cat.RECORDINGS_FILE}) nor a shard set (no {fmt.MANIFEST_FILE})")


def folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def action_stats(vectors: list) -> dict:
    """Mean, std and the largest norm of valid 3-vectors; None without any."""
    rows = np.array([v for v in vectors if v is not None], dtype=np.float64).reshape(-1, 3)
    if not len(rows):
        return {"count": 0, "mean": None, "std": None, "max_norm": None}
    return {"count": len(rows), "mean": rows.mean(0).round(6).tolist(), "std": rows.std(0).round(6).tolist(),
            "max_norm": round(float(np.linalg.norm(rows, axis=1).max()), 6)}


def inspect_catalog(path: Path) -> dict:
    rows = cat.read_recordings(path)  # checked: a damaged catalog gets a message naming the file
    ok = [r for r in rows if r.ok]
    by_env: dict[str, dict] = defaultdict(lambda: {"recordings": 0, "frames": 0})
    for r in ok:
        by_env[r.env]["recordings"] += 1
        by_env[r.env]["frames"] += r.frames_kept
    actions, raw = [], []
    for r in ok:
        t = cat.read_frames(path, r.id, columns=["action", "raw_action"])
        actions += t.column("action").to_pylist()
        raw += t.column("raw_action").to_pylist()
    meta = cat.read_catalog_json(path) or {}
    return {
        "kind": "catalog", "path": str(path), "format_version": meta.get("format_version"),
        "settings": {k: v for k, v in meta.items() if k not in ("format", "format_version")},
        "recordings": len(rows), "ok": len(ok), "errors": [{"name": r.name, "error": r.error}
                                                          for r in rows if not r.ok],
        "frames": sum(r.frames_kept for r in ok), "duration_s": round(sum(r.duration or 0 for r in ok), 3),
        "tasks": dict(Counter(r.task for r in ok)), "envs": dict(sorted(by_env.items())),
        "pose_sources": dict(Counter(r.pose_source for r in ok)),
        "with_telemetry": sum(bool(r.telemetry) for r in ok), "bytes": folder_bytes(path),
        "action": action_stats(actions), "raw_action": action_stats(raw),
    }


def inspect_shards(path: Path) -> dict:
    manifest = json.loads((path / fmt.MANIFEST_FILE).read_text())
    index = pq.read_table(path / fmt.INDEX_FILE, columns=["split", "env", "recording", "is_context", "action"])
    splits: dict[str, dict] = {}
    cols = index.to_pydict()
    for split in fmt.SPLITS:
        sel = [i for i, s in enumerate(cols["split"]) if s == split]
        if not sel:
            continue
        home = [i for i in sel if not cols["is_context"][i]]
        shards = [s for s in manifest.get("shards", []) if s.get("split") == split]
        splits[split] = {
            "shards": len(shards), "samples": len(home), "context_samples": len(sel) - len(home),
            "bytes": sum(s.get("bytes", 0) for s in shards),
            "recordings": len({cols["recording"][i] for i in home}),
            "envs": dict(sorted(Counter(cols["env"][i] for i in home).items())),
            "action": action_stats([cols["action"][i] for i in home]),
        }
    return {"kind": "shards", "path": str(path), "format_version": manifest.get("format_version"),
            "options": manifest.get("options", {}), "splits": splits, "bytes": folder_bytes(path),
            "train_action_mean": manifest.get("action_mean"), "train_action_std": manifest.get("action_std")}


def summary_lines(summary: dict) -> list[str]:
    """A short human-readable rendering of ``inspect_path``'s dict."""
    mb = summary["bytes"] / 1e6
    if summary["kind"] == "catalog":
        lines = [f"catalog {summary['path']} (format {summary['format_version']}, {mb:.1f} MB)",
                 f"recordings: {summary['recordings']} ({summary['ok']} ok, {len(summary['errors'])} failed); "
                 f"frames: {summary['frames']}; video: {summary['duration_s']:.1f} s; "
                 f"with telemetry: {summary['with_telemetry']}",
                 f"tasks: {summary['tasks']}; pose sources: {summary['pose_sources']}",
                 "envs: " + ", ".join(f"{e} ({v['recordings']} rec, {v['frames']} frames)"
                                      for e, v in summary["envs"].items()),
                 f"actions: {summary['action']}"]
        return lines + [f"failed {e['name']}: {e['error']}" for e in summary["errors"]]
    lines = [f"shards {summary['path']} (format {summary['format_version']}, {mb:.1f} MB), "
             f"fraction {summary['options'].get('fraction')}, offset {summary['options'].get('offset')}"]
    for split, s in summary["splits"].items():
        lines.append(f"{split}: {s['shards']} shards, {s['samples']} samples (+{s['context_samples']} context), "
                     f"{s['recordings']} recordings, {s['bytes'] / 1e6:.1f} MB, envs {s['envs']}")
    lines.append(f"train action mean {summary['train_action_mean']}, std {summary['train_action_std']}")
    return lines
