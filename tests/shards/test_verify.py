"""``play verify`` passes a good shard set and names the shard and sample of each kind of damage."""

from __future__ import annotations

import io
import json
import shutil
import tarfile

import pytest

from playful.shards import format as fmt
from playful.shards.build import shard
from playful.shards.config import ShardConfig
from playful.shards.verify import verify


@pytest.fixture(scope="module")
def good(synth_catalog, tmp_path_factory):
    out = tmp_path_factory.mktemp("verify") / "shards"
    shard(ShardConfig(catalog=synth_catalog, out=out, val=0.25))
    return out


@pytest.fixture
def copy(good, tmp_path):
    target = tmp_path / "shards"
    shutil.copytree(good, target)
    return target


def first_train_shard(folder):
    return folder / fmt.shard_name("train", 0)


def test_a_good_set_verifies(good):
    report = verify(good)
    manifest = json.loads((good / fmt.MANIFEST_FILE).read_text())
    assert report.ok, [str(p) for p in report.problems]
    assert report.shards == len(manifest["shards"])
    assert report.samples == sum(s["samples"] for s in manifest["shards"])
    assert report.pairs == sum(s["pairs"] for s in manifest["splits"].values())


def test_a_flipped_byte_is_caught_and_named(copy):
    path = first_train_shard(copy)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    report = verify(copy)
    assert not report.ok
    assert any(p.shard == path.name and "sha256" in p.message for p in report.problems)


def test_a_truncated_shard_is_caught(copy):
    path = first_train_shard(copy)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 100])
    messages = [str(p) for p in verify(copy).problems]
    assert any(path.name in m and "does not read to its end" in m for m in messages), messages


def rewrite_with(path, rename):
    """Rewrite a tar, renaming members by ``rename(name) -> name`` (same bytes otherwise)."""
    src = tarfile.open(path)
    members = [(m, src.extractfile(m).read()) for m in src.getmembers()]
    src.close()
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as out:
        for m, data in members:
            m.name = rename(m.name)
            out.addfile(m, io.BytesIO(data))
    path.write_bytes(buf.getvalue())


def test_a_dotted_key_is_caught_with_its_sample(copy):
    path = first_train_shard(copy)
    first = tarfile.open(path).getnames()[0].split(".")[0]
    rewrite_with(path, lambda n: n.replace(first, first[:4] + "." + first[4:]) if n.startswith(first) else n)
    problems = verify(copy).problems
    assert any(p.shard == path.name and "dots" in p.message and p.key.startswith(first[:4] + ".")
               for p in problems), [str(p) for p in problems]


def test_bad_json_and_jpeg_are_named(copy):
    path = first_train_shard(copy)
    src = tarfile.open(path)
    members = [(m, src.extractfile(m).read()) for m in src.getmembers()]
    src.close()
    buf = io.BytesIO()
    broken_key = members[0][0].name.split(".")[0]
    with tarfile.open(fileobj=buf, mode="w") as out:
        for m, data in members:
            if m.name == f"{broken_key}.jpg":
                data = b"\xff\xd8 not a jpeg"
            if m.name == f"{broken_key}.json":
                meta = json.loads(data)
                meta.pop("gripper")
                meta["time"] = "soon"
                data = json.dumps(meta).encode()
            m.size = len(data)
            out.addfile(m, io.BytesIO(data))
    path.write_bytes(buf.getvalue())
    mine = [p.message for p in verify(copy).problems if p.key == broken_key]
    assert any("JPEG does not decode" in m for m in mine)
    assert any("missing ['gripper']" in m for m in mine)
    assert any("time='soon'" in m for m in mine)


def test_a_missing_shard_is_reported(copy):
    path = first_train_shard(copy)
    path.unlink()
    assert any(p.shard == path.name and p.message == "missing" for p in verify(copy).problems)


def test_a_set_of_an_older_version_is_named_with_the_way_to_rebuild_it(copy):
    manifest = json.loads((copy / fmt.MANIFEST_FILE).read_text())
    (copy / fmt.MANIFEST_FILE).write_text(json.dumps(manifest | {"format_version": 1}))
    report = verify(copy)
    assert not report.ok
    (problem,) = report.problems
    assert problem.shard == fmt.MANIFEST_FILE and "version 1" in problem.message and "--overwrite" in problem.message
