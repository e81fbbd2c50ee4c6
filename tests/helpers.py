"""Plain helpers shared by tests of several stages."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from playful.geometry import pose_from_tq

CATALOG_V1 = Path(__file__).parent / "fixtures" / "catalog-v1"  # made by the version 1 writers: see its README


def v1_catalog(folder: Path) -> Path:
    """A copy of CATALOG_V1 in ``folder``: even readers write into a catalog (its lock file)."""
    copy = Path(folder) / "catalog-v1"
    shutil.copytree(CATALOG_V1, copy)
    return copy


def read_tum(path) -> tuple[np.ndarray, np.ndarray]:
    """(times, T_wc) of a TUM file, read independently of the ingest readers under test."""
    rows = np.loadtxt(path, comments="#")
    return rows[:, 0], pose_from_tq(rows[:, 1:4], rows[:, 4:8])


def build_shards(catalog: Path, out: Path, *, shard_size: int = 400_000, **options) -> Path:
    """Shards of ``catalog`` in ``out``, cut small so a split spans several tars (ranks and workers need that)."""
    from playful.shards.build import read_recordings, write_shard_set
    from playful.shards.config import ShardConfig
    from playful.shards.manifest import describe_catalog

    config = ShardConfig(catalog=catalog, out=out, **options)
    out.mkdir(parents=True)
    rows = read_recordings(catalog)
    write_shard_set(config, out, rows, describe_catalog(catalog, rows), shard_size=shard_size)
    return out
