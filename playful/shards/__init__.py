"""WebDataset shards: selection (nested fractions, splits), writer, index, manifest, card, verify, readers.

``shard(ShardConfig(catalog=..., out=...))`` packs a catalog into shards (see
``format.py`` for the on-disk format); ``pairs``, ``frames`` and ``actions`` in
``readers.py`` stream them back as uint8 tensors.
"""

from playful.shards.config import ShardConfig

__all__ = ["ShardConfig", "ShardSummary", "shard"]


def __getattr__(name: str):
    # Lazy, so that reading the config does not import webdataset and pyarrow.
    if name in ("shard", "ShardSummary"):
        from playful.shards import build

        return getattr(build, name)
    raise AttributeError(f"module 'playful.shards' has no attribute {name!r}")
