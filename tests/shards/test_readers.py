"""Streaming readers over shards built here with webdataset.TarWriter, following playful.shards.format."""

from __future__ import annotations

import functools
import http.server
import io
import json
import logging
import pathlib
import pickle
import re
import threading

import cv2
import numpy as np
import pytest
import torch
import webdataset as wds
from torch.utils.data import DataLoader

from playful.shards import readers
from playful.shards.format import SAMPLE_FIELDS, sample_key, shard_name
from playful.shards.readers import ShardError, actions, collate, frames, pairs, shard_urls

H, W, OFFSET = 32, 48, 3


def red(recording: str, t: int) -> int:
    """The red level that identifies frame t of a recording (frames differ by >= 5)."""
    return (t * 5 + (40 if recording == "b2" else 0)) % 250


def frame_image(recording: str, t: int) -> np.ndarray:
    """(H, W, 3) RGB: red identifies the frame, green is flat, blue a horizontal ramp (channel order)."""
    img = np.empty((H, W, 3), np.uint8)
    img[..., 0], img[..., 1] = red(recording, t), 120
    img[..., 2] = np.linspace(0, 255, W, dtype=np.uint8)[None, :]
    return img


def jpeg(recording: str, t: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(frame_image(recording, t), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 95])
    return buf.tobytes()


def action_of(t: int) -> list[float]:
    return [t * 0.1, -t * 0.01, 0.5]


def sample_json(recording: str, t: int, n: int, *, context: bool, offset: int = OFFSET) -> dict:
    valid = t < n - 1 and t % 5 != 4
    meta = {
        "key": sample_key(recording, t), "recording": recording, "recording_name": "GX010001",
        "env": "kitchen", "task": "play", "split": "train", "frame_index": t, "time": t / 10,
        "pose": [0, 0, 0, 0, 0, 0, 1], "pose_valid": True, "pose_segment": None,
        "action": action_of(t) if valid else None, "raw_action": action_of(t) if valid else None,
        "rot_delta": [0, 0, 0], "action_valid": valid, "gripper": 0.5,
        "partner": sample_key(recording, t + offset) if t + offset < n and not context else None,
        "offset": offset, "is_context": context,
    }
    assert set(meta) == set(SAMPLE_FIELDS)
    return meta


def write_shard(path: pathlib.Path, segments, lengths: dict[str, int], *, context: bool = True,
                offset: int = OFFSET, extra=None) -> str:
    """segments: (recording, start, stop) at home here; context copies of the next ``offset`` frames follow."""
    with wds.TarWriter(str(path)) as w:
        for rec, start, stop in segments:
            n = lengths[rec]
            ctx = range(stop, min(stop + offset, n)) if context else range(0)
            for t, is_ctx in [(t, False) for t in range(start, stop)] + [(t, True) for t in ctx]:
                sample = {"__key__": sample_key(rec, t), "jpg": jpeg(rec, t),
                          "json": json.dumps(sample_json(rec, t, n, context=is_ctx, offset=offset)).encode()}
                sample.update((extra or {}).get(t, {}))
                w.write(sample)
    return str(path)


@pytest.fixture
def two_shards(tmp_path) -> list[str]:
    """a1: frames 0..39 over two shards (context 20..22 in the first); b2: 2 frames, too short for a pair."""
    lengths = {"a1": 40, "b2": 2}
    return [write_shard(tmp_path / shard_name("train", 0), [("a1", 0, 20)], lengths),
            write_shard(tmp_path / shard_name("train", 1), [("a1", 20, 40), ("b2", 0, 2)], lengths)]


@pytest.fixture
def four_shards(tmp_path) -> list[str]:
    """Four shards of 12 frames, one recording each."""
    lengths = {f"c{i}": 12 for i in range(4)}
    return [write_shard(tmp_path / shard_name("train", i), [(f"c{i}", 0, 12)], lengths) for i in range(4)]


def assert_frame(image: torch.Tensor, recording: str, t: int) -> None:
    assert image.dtype == torch.uint8 and image.shape == (3, H, W)
    assert image.stride() == (1, 3 * W, 3)  # a view of OpenCV's (H, W, 3) buffer
    expected = torch.from_numpy(frame_image(recording, t)).permute(2, 0, 1).float()
    assert (image.float() - expected).abs().mean() < 2.0  # JPEG error; neighbours differ by >= 5


# ---- pairs ---------------------------------------------------------------------------------------


def test_pairs_join_t_and_t_plus_offset_across_context_frames(two_shards):
    ds = pairs(two_shards, shuffle=0)
    got = list(ds)
    assert [(p["key"], p["partner"]) for p in got] == [
        (sample_key("a1", t), sample_key("a1", t + OFFSET)) for t in range(40 - OFFSET)]
    for p in got[::5] + got[-3:]:
        t = int(p["key"][-6:])
        assert_frame(p["image"], "a1", t)
        assert_frame(p["partner_image"], "a1", t + OFFSET)
    assert ds.stats.as_dict() == {"shards": 2, "bad_shards": 0, "samples": 45, "bad_samples": 0,
                                  "dropped_members": 0, "missing_partners": 0}


def test_pairs_decode_each_needed_jpeg_once(two_shards, monkeypatch):
    calls = []
    imdecode = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda *a: calls.append(1) or imdecode(*a))
    got = list(pairs(two_shards, shuffle=0))
    assert len(calls) == 23 + 20  # a1 frames + a1 context; b2 (no pair) never decoded
    # frame 3 is the partner of 0 and the anchor of 6: decoded once, the same (read-only) tensor in both
    assert got[0]["partner_image"] is got[3]["image"]


def test_pairs_meta_and_collate(two_shards):
    ds = pairs(two_shards, shuffle=0, meta=True).compose(wds.batched(8, collation_fn=collate))
    batch = next(iter(ds))
    assert batch["image"].shape == (8, 3, H, W) and batch["partner_image"].shape == (8, 3, H, W)
    assert [m["frame_index"] for m in batch["meta"]] == list(range(8))
    assert [m["frame_index"] for m in batch["partner_meta"]] == list(range(OFFSET, 8 + OFFSET))


def test_offset_mismatch_names_the_shard(two_shards):
    with pytest.raises(ValueError, match=r"train-000000\.tar was built for offset 3, not 2"):
        list(pairs(two_shards, offset=2, shuffle=0))


def test_missing_partner_is_counted_and_dropped(tmp_path, caplog):
    url = write_shard(tmp_path / "train-000000.tar", [("a1", 0, 20)], {"a1": 40}, context=False)
    ds = pairs(url, shuffle=0)
    with caplog.at_level(logging.WARNING, logger=readers.__name__):
        got = list(ds)
    assert [p["key"] for p in got] == [sample_key("a1", t) for t in range(17)]
    assert ds.stats.missing_partners == 3
    assert "partner of 3 anchors never came" in caplog.text and "train-000000.tar" in caplog.text


# ---- frames and actions --------------------------------------------------------------------------


def test_frames_exclude_context_copies(two_shards):
    got = list(frames(two_shards, shuffle=0))
    assert [f["key"] for f in got] == [sample_key("a1", t) for t in range(40)] + [sample_key("b2", t) for t in (0, 1)]
    assert_frame(got[21]["image"], "a1", 21)
    assert_frame(got[-1]["image"], "b2", 1)


def test_actions_only_valid_non_context(two_shards):
    got = list(actions(two_shards, shuffle=0))
    assert [a["key"] for a in got] == [sample_key("a1", t) for t in range(39) if t % 5 != 4] + [sample_key("b2", 0)]
    a = got[7]  # a1 frame 8
    assert a["action"].dtype == torch.float32 and a["action"].shape == (3,)
    assert torch.allclose(a["action"], torch.tensor(action_of(8), dtype=torch.float32))
    assert_frame(a["image"], "a1", 8)


# ---- order and seeding ---------------------------------------------------------------------------


def keys(ds) -> list[str]:
    return [s["key"] for s in ds]


def test_shuffle_is_seeded_and_per_epoch(four_shards):
    first = keys(pairs(four_shards, shuffle=20, seed=1))
    assert first == keys(pairs(four_shards, shuffle=20, seed=1))
    assert first != keys(pairs(four_shards, shuffle=20, seed=2))
    assert sorted(first) == sorted(keys(pairs(four_shards, shuffle=0)))
    ds = pairs(four_shards, shuffle=20, seed=1)
    auto = [keys(ds), keys(ds)]  # without set_epoch: epochs 0, 1 of this object
    assert auto[0] == first and auto[1] != first
    pinned = pairs(four_shards, shuffle=20, seed=1)
    pinned.set_epoch(1)
    assert keys(pinned) == auto[1] == keys(pinned)


def test_two_dataloader_workers_read_disjoint_shards_and_share_stats(four_shards):
    ds = frames(four_shards, shuffle=5, seed=3)
    loader = DataLoader(ds, batch_size=None, num_workers=2)
    got = keys(loader)
    assert len(got) == 48 and sorted(got) == sorted(keys(frames(four_shards, shuffle=0)))
    assert ds.stats.shards == 4 and ds.stats.samples == 4 * 12  # counted in the workers
    batches = list(DataLoader(pairs(four_shards, seed=3).compose(wds.batched(4, collation_fn=collate)),
                              batch_size=None, num_workers=2))
    assert sum(len(b["key"]) for b in batches) == 4 * 9 and batches[0]["image"].shape == (4, 3, H, W)


def test_split_by_node_from_rank_env(four_shards, monkeypatch):
    everything = keys(frames(four_shards, shuffle=0))
    monkeypatch.setenv("WORLD_SIZE", "2")
    per_rank = []
    for rank in (0, 1):
        monkeypatch.setenv("RANK", str(rank))
        per_rank.append(keys(frames(four_shards, shuffle=5, seed=7)))
    shards_of = [{k[:2] for k in ks} for ks in per_rank]  # recording = shard here
    assert shards_of[0].isdisjoint(shards_of[1]) and len(shards_of[0]) == len(shards_of[1]) == 2
    assert sorted(per_rank[0] + per_rank[1]) == sorted(everything)


def test_resampled_epochs_have_a_fixed_length_per_rank(four_shards, monkeypatch):
    ds = frames(four_shards, resampled=True, epoch_samples=25, seed=0, shuffle=10)
    assert len(keys(ds)) == 25
    assert len(keys(DataLoader(ds, batch_size=None, num_workers=2))) == 25  # split 13 + 12
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    assert len(keys(pairs(four_shards, resampled=True, epoch_samples=30, seed=0))) == 30
    with pytest.raises(ValueError, match="resampled=True"):
        frames(four_shards, epoch_samples=10)


def test_reader_pickles_for_spawned_workers(two_shards):
    ds = pairs(two_shards, shuffle=0)
    list(ds)
    copy = pickle.loads(pickle.dumps(ds))
    assert copy.stats.samples == 45 and keys(copy) == keys(ds)


# ---- URLs ----------------------------------------------------------------------------------------


def test_brace_pattern_pipe_and_http(two_shards, tmp_path):
    expected = keys(frames(two_shards, shuffle=0))
    assert keys(frames(str(tmp_path / "train-{000000..000001}.tar"), shuffle=0)) == expected
    assert keys(frames([f"pipe:cat {u}" for u in two_shards], shuffle=0)) == expected

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(tmp_path)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        base = f"http://127.0.0.1:{server.server_address[1]}"
        ds = frames([f"{base}/train-000000.tar", f"{base}/missing.tar", f"{base}/train-000001.tar"], shuffle=0)
        assert keys(ds) == expected
        assert ds.stats.bad_shards == 1  # curl -f: 404 -> failed exit status
    finally:
        server.shutdown()


def test_shard_urls_from_manifest_or_glob(tmp_path, two_shards):
    assert shard_urls(tmp_path, "train") == two_shards  # no manifest: glob
    manifest = {"format_version": 1, "shards": [{"name": "train-000001.tar", "split": "train"},
                                                {"name": "val-000000.tar", "split": "val"},
                                                {"name": "train-000000.tar", "split": "train"}]}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    assert shard_urls(tmp_path / "manifest.json", "train") == two_shards[::-1]
    assert shard_urls(tmp_path, "val", template="pipe:aws s3 cp s3://b/s/{name} -") == [
        "pipe:aws s3 cp s3://b/s/val-000000.tar -"]
    with pytest.raises(ValueError, match="valid: train, val, test"):
        shard_urls(tmp_path, "dev")
    manifest["shards"].append({"name": "../../etc/train-000009.tar", "split": "train"})
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="plain"):
        shard_urls(tmp_path, "train")
    (tmp_path / "manifest.json").write_text(json.dumps({"format_version": 99, "shards": []}))
    with pytest.raises(ValueError, match="format_version 99"):
        shard_urls(tmp_path, "train")


# ---- safety and damage ---------------------------------------------------------------------------


def test_unsafe_members_are_never_unpickled(tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps(_Touch(str(marker)))
    pickle.loads(payload)  # the payload is live: unpickling it runs code
    assert marker.exists()
    marker.unlink()
    object_npy = io.BytesIO()
    np.save(object_npy, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    plain_npy = io.BytesIO()
    np.save(plain_npy, np.arange(4, dtype=np.int16))
    extra = {1: {"pyd": payload, "pickle": payload, "pth": payload}, 2: {"npy": object_npy.getvalue()},
             3: {"npy": plain_npy.getvalue()}}
    url = write_shard(tmp_path / "train-000000.tar", [("a1", 0, 6)], {"a1": 6}, extra=extra)
    ds = frames(url, shuffle=0, meta=True)
    got = list(ds)
    assert not marker.exists()
    assert [f["key"] for f in got] == [sample_key("a1", t) for t in (0, 1, 3, 4, 5)]  # 2: object npy
    assert np.array_equal(got[2]["meta"]["npy"], np.arange(4))
    assert ds.stats.dropped_members == 3 and ds.stats.bad_samples == 1


class _Touch:
    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return pathlib.Path.touch, (pathlib.Path(self.path),)


def test_damaged_shards_are_skipped_and_counted(tmp_path, caplog):
    lengths = {f"c{i}": 12 for i in range(3)}
    good0 = write_shard(tmp_path / "train-000000.tar", [("c0", 0, 12)], lengths)
    cut = write_shard(tmp_path / "train-000001.tar", [("c1", 0, 12)], lengths)
    data = pathlib.Path(cut).read_bytes()
    pathlib.Path(cut).write_bytes(data[: len(data) // 2])
    junk = tmp_path / "train-000002.tar"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    good1 = write_shard(tmp_path / "train-000003.tar", [("c2", 0, 12)], lengths)
    ds = frames([good0, cut, str(junk), good1], shuffle=0)
    with caplog.at_level(logging.WARNING, logger=readers.__name__):
        got = keys(ds)
    assert got[:12] == [sample_key("c0", t) for t in range(12)]
    assert got[-12:] == [sample_key("c2", t) for t in range(12)]
    assert 0 < len(got) - 24 < 12  # the cut shard's samples before the damage
    assert ds.stats.bad_shards == 2 and ds.stats.shards == 2
    assert "train-000001.tar" in caplog.text and "train-000002.tar" in caplog.text
    with pytest.raises(ShardError, match=r"shard .*train-000001\.tar: unreadable"):
        list(frames([good0, cut, good1], shuffle=0, strict=True))


def test_undecodable_jpeg_is_skipped_or_raises_in_strict(tmp_path):
    bad = {5: {"jpg": b"\xff\xd8 not a jpeg"}, 9: {"jpg": jpeg("a1", 9)[:300]}}  # garbage; truncated
    url = write_shard(tmp_path / "train-000000.tar", [("a1", 0, 20)], {"a1": 20}, extra=bad)
    ds = frames(url, shuffle=0)
    assert keys(ds) == [sample_key("a1", t) for t in range(20) if t not in (5, 9)]
    assert ds.stats.bad_samples == 2
    ds = pairs(url, shuffle=0)
    assert {p["key"] for p in ds} == {sample_key("a1", t) for t in range(17) if t not in (2, 5, 6, 9)}
    assert ds.stats.bad_samples == 2 and ds.stats.missing_partners == 2  # anchors 2 and 6
    with pytest.raises(ShardError, match=r"train-000000\.tar, sample a1_000005: JPEG does not decode"):
        list(frames(url, shuffle=0, strict=True))


NESTED_JSON = b"[" * 200_000 + b"]" * 200_000  # RecursionError in json.loads, not a ValueError
# A valid sample JSON padded past the 1 MiB limit: only the size check can turn it away.
OVERSIZED_JSON = json.dumps(sample_json("a1", 5, 20, context=False) | {"pad": "x" * (1 << 20)}).encode()


@pytest.mark.parametrize("member, reason", [(NESTED_JSON, "JSON does not parse (RecursionError"),
                                            (OVERSIZED_JSON, "over the 1 MiB limit of a sample's JSON")])
def test_hostile_json_members_are_bad_samples_or_raise_in_strict(tmp_path, monkeypatch, member, reason):
    url = write_shard(tmp_path / "train-000000.tar", [("a1", 0, 20)], {"a1": 20}, extra={5: {"json": member}})
    parsed, loads = [], json.loads
    monkeypatch.setattr(json, "loads", lambda data, **kw: parsed.append(len(data)) or loads(data, **kw))
    ds = pairs(url, shuffle=0)
    assert {p["key"] for p in ds} == {sample_key("a1", t) for t in range(17) if t not in (2, 5)}
    assert ds.stats.as_dict() == {"shards": 1, "bad_shards": 0, "samples": 19, "bad_samples": 1,
                                  "dropped_members": 0, "missing_partners": 1}  # anchor 2 lost its partner
    ds = frames(url, shuffle=0)
    assert keys(ds) == [sample_key("a1", t) for t in range(20) if t != 5]
    assert (ds.stats.samples, ds.stats.bad_samples) == (19, 1)
    ds = actions(url, shuffle=0)
    assert keys(ds) == [sample_key("a1", t) for t in range(19) if t % 5 != 4 and t != 5]
    assert (ds.stats.samples, ds.stats.bad_samples) == (19, 1)
    assert max(parsed) < 1 << 20  # the oversized member never reached json.loads
    for view in (pairs, frames, actions):
        with pytest.raises(ShardError, match=rf"train-000000\.tar, sample a1_000005: .*{re.escape(reason)}"):
            list(view(url, shuffle=0, strict=True))


def test_resampled_over_unreadable_shards_gives_up(tmp_path):
    junk = tmp_path / "train-000000.tar"
    junk.write_bytes(b"\0" * 10)
    with pytest.raises(ShardError, match="no readable sample"):
        next(iter(frames(str(junk), resampled=True, handler=lambda exn: True)))


def test_collate_keeps_decoded_images_channels_last_with_the_same_values():
    hwc = [torch.randint(0, 256, (4, 5, 3), dtype=torch.uint8) for _ in range(3)]
    batch = collate([{"key": str(i), "image": t.permute(2, 0, 1)} for i, t in enumerate(hwc)])
    assert batch["image"].shape == (3, 3, 4, 5) and batch["key"] == ["0", "1", "2"]
    assert batch["image"].is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(batch["image"], torch.stack([t.permute(2, 0, 1).contiguous() for t in hwc]))
    planar = collate([{"image": torch.zeros(3, 4, 5)}, {"image": torch.ones(3, 4, 5)}])["image"]
    assert planar.is_contiguous() and planar[1].eq(1).all()  # other tensors stack as they are
