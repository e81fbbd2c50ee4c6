"""Streaming readers: shard tars -> (3, H, W) uint8 RGB tensors for temporal BYOL, single frames and BC.

    import webdataset as wds
    from torch.utils.data import DataLoader
    from playful.shards.readers import collate, pairs, shard_urls

    ds = pairs(shard_urls("shards", "train"), offset=3, seed=0)       # a torch IterableDataset
    loader = DataLoader(ds.compose(wds.batched(64, collation_fn=collate)), batch_size=None, num_workers=8)
    for epoch in range(epochs):
        ds.set_epoch(epoch)                    # reshuffles, like DistributedSampler.set_epoch
        for batch in loader: ...               # batch["image"], batch["partner_image"]: (64, 3, H, W) uint8
    ds.stats.as_dict()                         # shards, bad_shards, samples, bad_samples, ... (all workers)

Views yield plain dicts. Images are (3, H, W) uint8 RGB tensors: permuted views of OpenCV's (H, W, 3)
buffer (channels-last strides; ``.contiguous()`` gives a planar copy). In ``pairs`` a frame that is the
partner of t - offset and the anchor of t + offset is one tensor in both pairs: treat images as read-only
(batching copies them; ``clone()`` before editing in place).

- ``pairs``:   {"key", "image", "partner", "partner_image"} for every anchor t and its frame t + offset
- ``frames``:  {"key", "image"} for every frame at home in its shard (context copies excluded)
- ``actions``: {"key", "image", "action" (3,) float32} for non-context samples with ``action_valid``

``meta=True`` adds the sample JSON as "meta" (and "partner_meta"); batch those with ``collate``, which
stacks tensors and lists everything else (torch's default_collate fails on the JSON's nulls).

URLs: local paths, brace patterns (``shards/train-{000000..000003}.tar``), ``http(s)://`` (curl) and
``pipe:`` commands, opened by ``webdataset.gopen``. From S3, give per-shard commands such as
``pipe:aws s3 cp s3://bucket/shards/train-000000.tar -`` or ``pipe:s5cmd cat s3://bucket/...``
(``shard_urls(..., template="pipe:aws s3 cp s3://bucket/shards/{name} -")`` builds them). A ``pipe:`` URL
is a shell command: take URL lists only from people you trust. Shard *contents* are untrusted and read
by ``playful.shards.stream``: only .jpg, .json and plain .npy members, never a pickle.

Seeding: with epoch e (``set_epoch(e)``; otherwise the count of iterations of this object in this
process, 0, 1, ..., which restarts at 0 in non-persistent DataLoader workers) the shard list is shuffled
with ``make_seed(seed, e)``, identically on every rank and worker, and then dealt out by
``split_by_node`` (RANK/WORLD_SIZE env or torch.distributed) and ``split_by_worker``, so they read
disjoint shards. Resampled shard draws and the sample buffer use ``make_seed(seed, e, rank, worker,
salt)``. Same seed, epoch, world size and worker count -> same order. ``shuffle=0`` reads in order.
For DDP use ``resampled=True, epoch_samples=N``: every rank then yields exactly N samples per epoch
(split among its workers), where a fixed shard list gives ranks unequal shares and hangs the last step.

Errors: a corrupt or truncated shard, or a bad sample (missing member, a JSON member over 1 MiB, which
is never read, JSON that does not parse, however deeply nested, a JPEG that does not decode), is counted
in ``stats`` and passed to ``handler`` (default: log a warning, go on; samples read before the damage
are kept). ``strict=True`` raises ``ShardError`` naming the shard (and the key).
"""

from __future__ import annotations

import glob
import json
import logging
import os
import random
from dataclasses import dataclass
from functools import partial
from itertools import islice
from pathlib import Path
from typing import Callable, Iterable, Iterator

import torch
import webdataset as wds
from webdataset.shardlists import expand_urls
from webdataset.utils import make_seed, pytorch_worker_info

from playful.shards.format import FORMAT_VERSION, MANIFEST_FILE, SPLITS
from playful.shards.stream import (Handler, ReadStats, ShardError, decode_jpeg, parse_samples, read_shards, report,
                                   warn_and_continue)

__all__ = ["ReadStats", "ShardError", "ShardReader", "actions", "collate", "frames", "pairs", "shard_urls"]

log = logging.getLogger(__name__)

_SALT_RESAMPLE, _SALT_SAMPLES = 1, 2  # keep the two per-worker RNG streams apart
_GIVE_UP_EMPTY = 100  # resampled: this many unreadable draws in a row (at least) means no good shard


@dataclass
class _Epoch:
    """Seed and epoch shared by the stages of one reader (pickled along with them)."""

    seed: int
    value: int = -1
    pinned: bool = False


class ShardReader(wds.DataPipeline):
    """A webdataset pipeline with the reader's ``stats`` and ``set_epoch``."""

    def __init__(self, *stages, epoch: _Epoch, stats: ReadStats):
        super().__init__(*stages)
        self.epoch, self.stats = epoch, stats

    def set_epoch(self, epoch: int) -> None:
        self.epoch.value, self.epoch.pinned = int(epoch), True

    def __iter__(self):
        if not self.epoch.pinned:
            self.epoch.value += 1
        return super().__iter__()


# ---- shard order ---------------------------------------------------------------------------------


def shard_list(urls: list[str], *, epoch: _Epoch, shuffled: bool) -> Iterator[dict]:
    """{"url"} per shard; the order depends only on (seed, epoch), so every rank and worker agree."""
    urls = list(urls)
    if shuffled:
        random.Random(make_seed(epoch.seed, epoch.value)).shuffle(urls)
    for url in urls:
        yield {"url": url}


def resampled_shards(urls: list[str], *, epoch: _Epoch) -> Iterator[dict]:
    """Endless shard draws with replacement, independent per rank and worker."""
    rank, _, worker, _ = pytorch_worker_info()
    rng = random.Random(make_seed(epoch.seed, epoch.value, rank, worker, _SALT_RESAMPLE))
    while True:
        yield {"url": rng.choice(urls)}


# ---- views ---------------------------------------------------------------------------------------


def _decode(sample: dict, *, stats: ReadStats, handler: Handler) -> tuple[torch.Tensor | None, bool]:
    """(image or None, go on?) for one parsed sample; a failed decode is counted and reported."""
    image = decode_jpeg(sample["jpg"])
    if image is not None:
        return image, True
    err = ShardError(f"shard {sample['url']}, sample {sample['key']}: JPEG does not decode")
    return None, report(err, "bad_samples", stats=stats, handler=handler)


def _with_meta(out: dict, sample: dict, name: str = "meta") -> dict:
    out[name] = {**sample["meta"], "npy": sample["npy"]} if "npy" in sample else sample["meta"]
    return out


def form_pairs(samples: Iterable[dict], *, offset: int, stats: ReadStats, handler: Handler,
               meta: bool = False) -> Iterator[dict]:
    """Parsed samples in shard order -> pair dicts; a frame is decoded once, and only if it is needed.

    ``waiting`` maps a partner key to (partner frame, anchors waiting for it), oldest first: an anchor
    stays from t until t + offset arrives (so at most ``offset`` of them in a good shard). One whose
    partner is passed, or whose shard or recording ends first, is counted as missing and dropped.
    """
    waiting: dict[str, tuple[int | None, list[dict]]] = {}
    limit, prev = 4 * offset + 64, None
    for s in samples:
        m = s["meta"]
        if m["offset"] != offset:
            raise ValueError(f"shard {s['url']} was built for offset {m['offset']}, not {offset}: "
                             f"pass offset={m['offset']} or use shards built for {offset}")
        here = (s["url"], m["recording"], m["frame_index"])
        if prev is not None and (here[:2] != prev[:2] or here[2] <= prev[2]):
            _drop(waiting, len(waiting), prev[0], stats)  # another shard or recording, or a re-drawn shard
        while waiting and (len(waiting) > limit or _oldest_passed(waiting, _frame_of(s["key"]))):
            _drop(waiting, 1, s["url"], stats)
        prev, anchors = here, waiting.pop(s["key"], (None, []))[1]
        is_anchor = m["partner"] is not None and not m["is_context"]
        if not anchors and not is_anchor:
            continue  # nobody needs this frame: never decoded
        image, go_on = _decode(s, stats=stats, handler=handler)
        if image is None:
            _lost([a["key"] for a in anchors], s["url"], stats)
            if not go_on:
                return
            continue
        for anchor in anchors:
            yield _pair(anchor, s, image, meta)  # the same tensor as in the pair this frame anchors
        if is_anchor:
            waiting.setdefault(m["partner"], (_frame_of(m["partner"]), []))[1].append({**s, "image": image})
    _drop(waiting, len(waiting), prev[0] if prev else "", stats)


def _pair(anchor: dict, partner: dict, partner_image: torch.Tensor, meta: bool) -> dict:
    out = {"key": anchor["key"], "image": anchor["image"], "partner": partner["key"], "partner_image": partner_image}
    return _with_meta(_with_meta(out, anchor), partner, "partner_meta") if meta else out


def _frame_of(key: str) -> int | None:
    """Frame number of a ``<recording>_<frame:06d>`` key, None if the key has another shape."""
    tail = key.rpartition("_")[2]
    return int(tail) if tail.isdigit() else None


def _oldest_passed(waiting: dict, frame: int | None) -> bool:
    """Samples come in recording order: once past frame f, the partner with frame f will not come."""
    partner_frame = next(iter(waiting.values()))[0]
    return None not in (partner_frame, frame) and partner_frame < frame


def _drop(waiting: dict, n: int, url: str, stats: ReadStats) -> None:
    """Drop the ``n`` oldest waiting partner keys and count their anchors as missing partners."""
    _lost([a["key"] for _ in range(n) for a in waiting.pop(next(iter(waiting)))[1]], url, stats)


def _lost(anchor_keys: list[str], url: str, stats: ReadStats) -> None:
    if anchor_keys:
        stats.add("missing_partners", len(anchor_keys))
        log.warning("shard %s: the partner of %d anchors never came (first: %s); dropped them",
                    url, len(anchor_keys), anchor_keys[0])


def select(samples: Iterable[dict], *, actions: bool) -> Iterator[dict]:
    """Frames at home in their shard; with ``actions``, only those with a valid action (BC)."""
    for s in samples:
        if not s["meta"]["is_context"] and (s["meta"]["action_valid"] or not actions):
            yield s


def decode_frames(samples: Iterable[dict], *, stats: ReadStats, handler: Handler, actions: bool,
                  meta: bool = False) -> Iterator[dict]:
    """Selected samples -> {"key", "image"[, "action" (3,) float32][, "meta"]}."""
    for s in samples:
        image, go_on = _decode(s, stats=stats, handler=handler)
        if image is None:
            if not go_on:
                return
            continue
        out = {"key": s["key"], "image": image}
        if actions:
            out["action"] = torch.tensor(s["meta"]["action"], dtype=torch.float32)
        yield _with_meta(out, s) if meta else out


# ---- loading: order, shuffling, epochs -----------------------------------------------------------


def shuffled(samples: Iterable, *, bufsize: int, epoch: _Epoch) -> Iterator:
    """webdataset's shuffle buffer, seeded per (seed, epoch, rank, worker) when iteration starts."""
    rank, _, worker, _ = pytorch_worker_info()
    seed = make_seed(epoch.seed, epoch.value, rank, worker, _SALT_SAMPLES)
    return wds.shuffle(bufsize, initial=bufsize, seed=seed)(iter(samples))


def take_epoch(samples: Iterable, *, n: int) -> Iterator:
    """This worker's share of ``n`` samples per rank: workers together yield exactly ``n``."""
    _, _, worker, num_workers = pytorch_worker_info()
    return islice(samples, n // num_workers + (worker < n % num_workers))


def _reader(urls, view: Callable[[ReadStats, Handler], tuple[list, list]], *, shuffle: int, seed: int,
            resampled: bool, epoch_samples: int | None, strict: bool, handler: Handler | None,
            stats: ReadStats | None) -> ShardReader:
    """shards -> read -> parse -> view stages; ``view`` gives the stages before and after the shuffle buffer."""
    urls = _expand(urls)
    if shuffle < 0 or (epoch_samples is not None and epoch_samples < 1):
        raise ValueError(f"shuffle {shuffle} must be >= 0 and epoch_samples {epoch_samples} >= 1 (or None)")
    if epoch_samples is not None and not resampled:
        raise ValueError("epoch_samples needs resampled=True: an epoch of a fixed shard list ends with its data")
    epoch, stats = _Epoch(seed), stats if stats is not None else ReadStats()
    handler = handler or (wds.reraise_exception if strict else warn_and_continue)
    if resampled:
        source = [partial(resampled_shards, urls, epoch=epoch)]
    else:
        source = [partial(shard_list, urls, epoch=epoch, shuffled=shuffle > 0), wds.split_by_node, wds.split_by_worker]
    give_up = max(_GIVE_UP_EMPTY, 10 * len(urls)) if resampled else None
    before, after = view(stats, handler)
    stages = [*source,
              partial(read_shards, stats=stats, handler=handler, give_up=give_up),
              partial(parse_samples, stats=stats, handler=handler),
              *before,
              *([partial(shuffled, bufsize=shuffle, epoch=epoch)] if shuffle > 0 else []),
              *after,
              *([partial(take_epoch, n=epoch_samples)] if epoch_samples is not None else [])]
    return ShardReader(*stages, epoch=epoch, stats=stats)


def _expand(urls) -> list[str]:
    items = [urls] if isinstance(urls, (str, os.PathLike)) else list(urls)
    expanded = [u for item in items for u in expand_urls(os.fspath(item))]
    if not expanded:
        raise ValueError(f"no shard URLs in {urls!r}")
    return expanded


def pairs(urls, *, offset: int = 3, shuffle: int = 1000, seed: int = 0, resampled: bool = False,
          epoch_samples: int | None = None, strict: bool = False, handler: Handler | None = None,
          stats: ReadStats | None = None, meta: bool = False) -> ShardReader:
    """(t, t + offset) pairs {"key", "image", "partner", "partner_image"}, images (3, H, W) uint8 RGB.

    ``offset`` must be the one the shards were built for (else ValueError naming the shard). The shuffle
    buffer holds decoded pairs: between 1 and 2 x ``shuffle`` frames of memory per worker (0.26 MB each
    at 342x256).
    """
    if offset < 1:
        raise ValueError(f"offset must be at least 1 frame, got {offset}")

    def view(stats, handler):
        return [partial(form_pairs, offset=offset, stats=stats, handler=handler, meta=meta)], []

    return _reader(urls, view, shuffle=shuffle, seed=seed, resampled=resampled, epoch_samples=epoch_samples,
                   strict=strict, handler=handler, stats=stats)


def frames(urls, *, shuffle: int = 1000, seed: int = 0, resampled: bool = False, epoch_samples: int | None = None,
           strict: bool = False, handler: Handler | None = None, stats: ReadStats | None = None,
           meta: bool = False) -> ShardReader:
    """Single frames {"key", "image"}, context copies excluded (instance BYOL, autoencoders)."""
    return _reader(urls, partial(_frame_view, actions=False, meta=meta), shuffle=shuffle, seed=seed,
                   resampled=resampled, epoch_samples=epoch_samples, strict=strict, handler=handler, stats=stats)


def actions(urls, *, shuffle: int = 1000, seed: int = 0, resampled: bool = False, epoch_samples: int | None = None,
            strict: bool = False, handler: Handler | None = None, stats: ReadStats | None = None,
            meta: bool = False) -> ShardReader:
    """BC samples {"key", "image", "action" (3,) float32}: non-context samples with action_valid."""
    return _reader(urls, partial(_frame_view, actions=True, meta=meta), shuffle=shuffle, seed=seed,
                   resampled=resampled, epoch_samples=epoch_samples, strict=strict, handler=handler, stats=stats)


def _frame_view(stats: ReadStats, handler: Handler, *, actions: bool, meta: bool) -> tuple[list, list]:
    # The shuffle buffer goes between select and decode, so it holds JPEG bytes rather than frames.
    return ([partial(select, actions=actions)],
            [partial(decode_frames, stats=stats, handler=handler, actions=actions, meta=meta)])


# ---- batching and shard lists --------------------------------------------------------------------


def collate(samples: list[dict]) -> dict:
    """Batch dicts: tensors stacked to (B, ...), every other field (keys, meta) kept as a list.

    Images stay in the memory order they were decoded in: a batch of (3, H, W) views of
    (H, W, 3) buffers is a (B, 3, H, W) tensor with channels-last strides, a plain copy
    (about 6x faster than transposing to planar; ``.contiguous()`` gives planar).
    """
    first = samples[0]
    return {k: _stack([s[k] for s in samples]) if isinstance(first[k], torch.Tensor) else [s[k] for s in samples]
            for k in first}


def _stack(tensors: list[torch.Tensor]) -> torch.Tensor:
    first = tensors[0]
    if first.dim() == 3 and first.permute(1, 2, 0).is_contiguous():  # a view of an (H, W, C) buffer
        return torch.stack([t.permute(1, 2, 0) for t in tensors]).permute(0, 3, 1, 2)
    return torch.stack(tensors)


def shard_urls(folder_or_manifest: str | os.PathLike, split: str, *, template: str | None = None) -> list[str]:
    """A split's shards, in order, from ``manifest.json`` (its "shards": [{"name", "split"}, ...]), else by
    globbing ``{split}-*.tar``. ``template`` (e.g. "pipe:aws s3 cp s3://bucket/shards/{name} -") turns each
    shard name into a URL; by default it is the local path."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    path = Path(folder_or_manifest)
    manifest = path if path.is_file() else path / MANIFEST_FILE
    folder = manifest.parent
    if manifest.is_file():
        entries = _manifest(manifest).get("shards")
        if not isinstance(entries, list):
            raise ValueError(f"{manifest}: 'shards' must be a list of {{name, split}} entries")
        names = [e["name"] for e in entries if isinstance(e, dict) and e.get("split") == split]
        bad = [n for n in names if not isinstance(n, str) or Path(n).name != n or not n.endswith(".tar")]
        if bad:
            raise ValueError(f"{manifest}: shard names must be plain *.tar file names, got {bad[:3]}")
    else:
        names = sorted(Path(p).name for p in glob.glob(str(folder / f"{glob.escape(split)}-*.tar")))
    if not names:
        raise ValueError(f"no {split!r} shards in {folder} (looked for {manifest.name}, then {split}-*.tar)")
    return [template.format(name=n) if template else str(folder / n) for n in names]


def _manifest(path: Path) -> dict:
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exn:
        raise ValueError(f"{path}: not a readable JSON manifest ({exn})") from None
    version = manifest.get("format_version") if isinstance(manifest, dict) else None
    if not isinstance(manifest, dict) or (isinstance(version, int) and version > FORMAT_VERSION):
        raise ValueError(f"{path}: format_version {version!r}; this reader knows versions up to {FORMAT_VERSION}")
    return manifest
