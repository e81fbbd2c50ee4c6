"""What describes a shard set: index.parquet, manifest.json, the per-split wids indexes.

Everything here is a pure function of the written shards' (info, metas) and the
options, so the same catalog and options give byte-identical files.

Catalog fingerprint: sha256 of the canonical JSON (sorted keys, no spaces) of
``{"catalog": <catalog.json or null>, "recordings": [...]}`` where each
recordings.parquet row, sorted by id, contributes ``id``, ``status``, ``task``,
``env``, ``frames_kept``, ``settings`` and the byte size of its frames file (null
when there is none). It changes when a recording is added, re-ingested with
other settings or rewritten, and not when the catalog folder moves.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from playful import __version__
from playful.atomic import write_json_atomic
from playful.ingest import catalog as cat

from . import format as fmt
from .config import ShardConfig
from .writer import ShardInfo

_INDEX_FIELDS = [f.name for f in fmt.INDEX_SCHEMA if f.name != "shard"]


def canonical_json(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _catalog_json(catalog: Path) -> dict | None:
    path = Path(catalog) / cat.CATALOG_JSON
    return json.loads(path.read_text()) if path.is_file() else None


def catalog_fingerprint(catalog: Path, rows: Iterable[cat.RecordingRow]) -> str:
    """sha256 over catalog.json, the recordings' ids, settings, frame counts and frames-file sizes."""
    recs = []
    for r in sorted(rows, key=lambda r: r.id):
        path = cat.frames_path(catalog, r.id)
        size = path.stat().st_size if path.is_file() else None
        recs.append({k: getattr(r, k) for k in ("id", "status", "task", "env", "frames_kept", "settings")}
                    | {"frames_bytes": size})
    payload = canonical_json({"catalog": _catalog_json(catalog), "recordings": recs})
    return hashlib.sha256(payload.encode()).hexdigest()


def describe_catalog(catalog: Path, rows: list[cat.RecordingRow]) -> dict:
    """The manifest's ``catalog`` entry: path as given, fingerprint, catalog-wide settings."""
    meta = _catalog_json(catalog) or {}
    settings = {k: v for k, v in meta.items() if k not in ("format", "format_version")}
    return {"path": str(catalog), "fingerprint": catalog_fingerprint(catalog, rows), "settings": settings,
            "recordings": len(rows)}


def manifest_options(config: ShardConfig) -> dict:
    """The options as recorded: all of ``to_json_dict`` but ``overwrite``, which is how, not what."""
    options = config.to_json_dict()
    options.pop("overwrite")
    return options


class IndexWriter:
    """index.parquet, one row group per shard, rows in tar order (context rows included)."""

    def __init__(self, path: Path):
        self._writer = pq.ParquetWriter(path, fmt.INDEX_SCHEMA, compression="zstd")

    def add(self, shard: str, metas: list[dict]) -> None:
        cols = {name: [m[name] for m in metas] for name in _INDEX_FIELDS}
        cols["shard"] = [shard] * len(metas)
        self._writer.write_table(pa.table(cols, schema=fmt.INDEX_SCHEMA))

    def close(self) -> None:
        self._writer.close()


@dataclass
class ActionStats:
    """Count-weighted mean and variance of 3-vectors, merged per batch (Chan et al.)."""

    count: int = 0
    mean: np.ndarray = field(default_factory=lambda: np.zeros(3))
    m2: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def add(self, vectors: list) -> None:
        x = np.asarray(vectors, dtype=np.float64).reshape(-1, 3)  # (N, 3)
        if not len(x):
            return
        n, mu = len(x), x.mean(0)
        delta, total = mu - self.mean, self.count + n
        self.m2 = self.m2 + ((x - mu) ** 2).sum(0) + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.count = total

    def as_dict(self) -> dict:
        """Population std (ddof 0); None without samples."""
        if not self.count:
            return {"action_count": 0, "action_mean": None, "action_std": None}
        std = np.sqrt(self.m2 / self.count)
        return {"action_count": self.count, "action_mean": [float(v) for v in self.mean],
                "action_std": [float(v) for v in std]}


def bc_actions(metas: list[dict]) -> list:
    """Actions of the BC samples among ``metas``: valid, finite, not context copies."""
    return [m["action"] for m in metas if m["action_valid"] and not m["is_context"]
            and m["action"] is not None and all(np.isfinite(m["action"]))]


@dataclass(frozen=True)
class SplitSummary:
    """One split of a shard set: an entry of the manifest's ``splits``."""

    shards: int
    samples: int  # anchors: every sample but the context copies
    context_samples: int  # copies of the next shard's first frames, so pairs need not cross a shard
    pairs: int  # anchors with a partner
    bytes: int  # of its tars
    recordings: int
    envs: dict[str, int]  # env -> recordings, sorted by env

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> SplitSummary:
        return cls(**{f.name: d[f.name] for f in fields(cls)})


@dataclass
class Tally:
    """Running totals over the written shards, for the manifest and the card."""

    shards: list[ShardInfo] = field(default_factory=list)
    stats: ActionStats = field(default_factory=ActionStats)
    pairs: Counter = field(default_factory=Counter)                  # split -> anchors
    recordings: dict[str, dict] = field(default_factory=dict)        # id -> name, env, split, samples

    def add(self, info: ShardInfo, metas: list[dict]) -> None:
        self.shards.append(info)
        home = [m for m in metas if not m["is_context"]]
        if info.split == "train":
            self.stats.add(bc_actions(home))
        self.pairs[info.split] += sum(m["partner"] is not None for m in home)
        for m in home:
            rec = self.recordings.setdefault(m["recording"], {
                "name": m["recording_name"], "env": m["env"], "task": m["task"], "split": m["split"], "samples": 0})
            rec["samples"] += 1

    def splits(self) -> dict[str, SplitSummary]:
        out = {}
        for split in fmt.SPLITS:
            shards = [s for s in self.shards if s.split == split]
            if not shards:
                continue
            recs = [r for r in self.recordings.values() if r["split"] == split]
            out[split] = SplitSummary(shards=len(shards), samples=sum(s.samples for s in shards),
                                      context_samples=sum(s.context_samples for s in shards),
                                      pairs=self.pairs[split], bytes=sum(s.bytes for s in shards),
                                      recordings=len(recs), envs=dict(sorted(Counter(r["env"] for r in recs).items())))
        return out


def build_manifest(config: ShardConfig, catalog: dict, tally: Tally, index_sha256: str) -> dict:
    """manifest.json; ``catalog`` is ``describe_catalog``'s entry."""
    recordings = [{"id": rid, **r} for rid, r in sorted(tally.recordings.items(),
                                                       key=lambda kv: (kv[1]["split"], kv[1]["env"], kv[1]["name"]))]
    return {
        "format": fmt.FORMAT, "format_version": fmt.FORMAT_VERSION, "software_version": __version__,
        "options": manifest_options(config),
        "catalog": catalog,
        "index": {"file": fmt.INDEX_FILE, "sha256": index_sha256},
        "shards": [{"name": s.name, "split": s.split, "sha256": s.sha256, "samples": s.samples,
                    "context_samples": s.context_samples, "bytes": s.bytes} for s in tally.shards],
        "splits": {name: s.to_dict() for name, s in tally.splits().items()},
        **tally.stats.as_dict(),
        "recordings": recordings,
    }


def wids_index(split: str, shards: list[dict]) -> dict:
    """wids-shard-index-v1 of one split; urls are relative to the index file (same folder).

    ``nsamples`` counts every sample in the tar, context copies included, because
    wids indexes tar members; readers skip ``is_context`` samples themselves.
    """
    return {"__kind__": fmt.WIDS_FORMAT, "wids_version": 1, "name": f"{fmt.FORMAT}-{split}",
            "shardlist": [{"url": s["name"], "nsamples": s["samples"] + s["context_samples"], "filesize": s["bytes"]}
                          for s in shards if s["split"] == split]}


def write_descriptors(folder: Path, manifest: dict) -> None:
    """The per-split wids indexes, then manifest.json (last: its presence marks a finished set)."""
    for split in manifest["splits"]:
        write_json_atomic(Path(folder) / fmt.WIDS_PATTERN.format(split=split),
                              wids_index(split, manifest["shards"]), allow_nan=False)
    write_json_atomic(Path(folder) / fmt.MANIFEST_FILE, manifest, allow_nan=False)


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
