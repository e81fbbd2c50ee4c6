"""``play verify`` passes a good shard set and names the shard and sample of each kind of damage."""

from __future__ import annotations

import io
import json
import shutil
import tarfile

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from playful.cli import app
from playful.shards import format as fmt
from playful.shards.build import shard
from playful.shards.config import ShardConfig
from playful.shards.manifest import file_sha256, wids_index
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
    assert sorted(p.name for p in good.iterdir()) == sorted(
        [s["name"] for s in manifest["shards"]] + [fmt.INDEX_FILE, fmt.MANIFEST_FILE, fmt.CARD_FILE]
        + [fmt.WIDS_PATTERN.format(split=s) for s in manifest["splits"]])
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
    assert any(p.file == path.name and "sha256" in p.message for p in report.problems)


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
    assert any(p.file == path.name and "dots" in p.message and p.key.startswith(first[:4] + ".")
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
    assert any(p.file == path.name and p.message == "missing" for p in verify(copy).problems)


def test_a_set_of_an_older_version_is_named_with_the_way_to_rebuild_it(copy):
    manifest = json.loads((copy / fmt.MANIFEST_FILE).read_text())
    (copy / fmt.MANIFEST_FILE).write_text(json.dumps(manifest | {"format_version": 1}))
    report = verify(copy)
    assert not report.ok
    (problem,) = report.problems
    assert problem.file == fmt.MANIFEST_FILE and "version 1" in problem.message
    assert problem.fix.startswith("rebuild the set: play shard ") and f"--out {copy} --overwrite" in problem.fix


# ---- everything the manifest promises ------------------------------------------------------------


def found(report) -> list[tuple[str, str | None, str]]:
    return [(p.file, p.key, p.message) for p in report.problems]


def read_manifest(folder) -> dict:
    return json.loads((folder / fmt.MANIFEST_FILE).read_text())


def write_manifest(folder, manifest: dict) -> None:
    (folder / fmt.MANIFEST_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True))


def reseal(folder) -> None:
    """Recompute every checksum, size and count the way a careful tamperer would: tars, index, wids."""
    manifest = read_manifest(folder)
    for entry in manifest["shards"]:
        path = folder / entry["name"]
        entry["sha256"], entry["bytes"] = file_sha256(path), path.stat().st_size
    manifest["index"]["sha256"] = file_sha256(folder / fmt.INDEX_FILE)
    for split in manifest["splits"]:
        (folder / fmt.WIDS_PATTERN.format(split=split)).write_text(json.dumps(wids_index(split, manifest["shards"])))
    write_manifest(folder, manifest)


def edit_member(path, ext: str, edit, *, pick=None) -> str:
    """Rewrite the tar with ``edit(bytes) -> bytes`` applied to the ``ext`` member of one sample (the first
    home sample ``pick(meta)`` accepts, else the first); returns that sample's key."""
    with tarfile.open(path) as src:
        members = [(m, src.extractfile(m).read()) for m in src.getmembers()]
    metas = [json.loads(d) for m, d in members if m.name.endswith(".json")]
    key = next(m["key"] for m in metas if not m["is_context"] and (pick is None or pick(m)))
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as out:
        for m, data in members:
            if m.name == f"{key}.{ext}":
                data = edit(data)
                m.size = len(data)
            out.addfile(m, io.BytesIO(data))
    path.write_bytes(buf.getvalue())
    return key


def test_index_actions_changed_are_caught_by_checksum_and_by_the_tars(copy):
    path = copy / fmt.INDEX_FILE
    table = pq.read_table(path)
    actions = pa.array([[999.0] * 3] * len(table), fmt.INDEX_SCHEMA.field("action").type)
    pq.write_table(table.set_column(table.schema.get_field_index("action"), "action", actions), path)
    assert found(verify(copy))[:1] == [(fmt.INDEX_FILE, None, "sha256 differs from manifest.json's index.sha256 "
                                         "(the file changed or is corrupt)")]
    manifest = read_manifest(copy)
    manifest["index"]["sha256"] = file_sha256(path)
    write_manifest(copy, manifest)
    problems = verify(copy).problems
    assert {p.file for p in problems} == {fmt.INDEX_FILE}
    assert len(problems) == len(manifest["shards"])  # one per shard, naming it
    first = problems[0]
    assert f"for {fmt.shard_name('train', 0)} differ from the tar's JSON" in first.message
    assert "action is [999.0, 999.0, 999.0] in the index" in first.message and first.key


def test_edited_action_statistics_are_recomputed_and_caught(copy):
    manifest = read_manifest(copy)
    mean, std = manifest["action_mean"], manifest["action_std"]
    write_manifest(copy, manifest | {"action_mean": [mean[0] + 0.01, *mean[1:]], "action_std": [1.0, 1.0, 1.0]})
    problems = found(verify(copy))
    assert [(f, k, m.split(" is ")[0]) for f, k, m in problems] == [
        (fmt.MANIFEST_FILE, None, "action_mean"), (fmt.MANIFEST_FILE, None, "action_std")]
    assert f"the train shards give {mean}" in problems[0][2]


def test_edited_counts_and_recording_samples_are_caught(copy):
    manifest = read_manifest(copy)
    manifest["shards"][0]["samples"] += 1
    manifest["splits"]["train"]["samples"] += 1
    manifest["recordings"][0]["samples"] -= 1
    rec = manifest["recordings"][0]
    write_manifest(copy, manifest)
    problems = found(verify(copy))
    first = manifest["shards"][0]
    assert (first["name"], None, f"{first['samples'] - 1} samples + {first['context_samples']} context, "
            f"manifest.json says {first['samples']} + {first['context_samples']}") in problems
    train = manifest["splits"]["train"]["samples"]
    assert (fmt.MANIFEST_FILE, None, f"splits.train.samples is {train}, the tars give {train - 1}") in problems
    assert (fmt.MANIFEST_FILE, None, f"recording {rec['id']}: samples is {rec['samples']}, "
            f"the tars give {rec['samples'] + 1}") in problems
    assert len(problems) == 3


def test_a_corrupted_and_a_deleted_wids_index_are_caught(copy):
    (copy / "train.wids.json").write_text('{"__kind__": "wids-shard-index-v1", "shardl')
    (copy / "val.wids.json").unlink()
    problems = found(verify(copy))
    assert [(f, m.split(":")[0]) for f, _, m in problems] == [("train.wids.json", "does not parse"),
                                                               ("val.wids.json", "missing")]


def test_a_wids_count_that_disagrees_with_its_tar_is_caught(copy):
    path = copy / "train.wids.json"
    index = json.loads(path.read_text())
    index["shardlist"][0]["nsamples"] += 1
    path.write_text(json.dumps(index))
    ((file, key, message),) = found(verify(copy))
    assert file == "train.wids.json" and key is None
    assert message.startswith(f"its entry for {fmt.shard_name('train', 0)} is ") and "the tar gives" in message


def test_stray_files_are_named_with_the_fix(copy):
    (copy / "notes.txt").write_text("mine")
    (copy / "extra").mkdir()
    shutil.copy(first_train_shard(copy), copy / fmt.shard_name("train", 99))
    problems = verify(copy).problems
    assert [(p.file, p.message.split(":")[0]) for p in problems] == [
        ("extra", "stray folder"), ("notes.txt", "stray file"), (fmt.shard_name("train", 99), "stray file")]
    assert "manifest.json does not list" in problems[2].message
    assert problems[1].fix == f"move {copy / 'notes.txt'} out of {copy}, or delete it"


def test_a_jpeg_without_its_end_marker_is_caught_with_checksums_recomputed(copy):
    path = first_train_shard(copy)
    key = edit_member(path, "jpg", lambda data: data[:-2])
    reseal(copy)
    assert found(verify(copy)) == [(path.name, key, "the JPEG does not decode: no end-of-image marker (FF D9), "
                                    "it is cut short; readers drop the sample")]


def test_a_nan_action_is_caught_with_checksums_recomputed(copy):
    path = first_train_shard(copy)

    def nan_action(data):
        meta = json.loads(data)
        return json.dumps(meta | {"action": [float("nan"), *meta["action"][1:]]}).encode()

    key = edit_member(path, "json", nan_action, pick=lambda m: m["action_valid"])
    reseal(copy)
    ((file, got_key, message),) = found(verify(copy))
    assert (file, got_key) == (path.name, key)
    assert message.startswith("action [nan, ") and message.endswith("is not 3 finite numbers")


@pytest.mark.parametrize("member, expected", [
    (b"[" * 200_000 + b"]" * 200_000, "the JSON does not parse (RecursionError: "),
    (json.dumps({"pad": "x" * (2 << 20)}).encode(), "the .json member is 2097163 bytes, over the 1 MiB limit"),
])
def test_a_hostile_json_member_is_a_problem_without_a_traceback(copy, member, expected):
    path = first_train_shard(copy)
    key = edit_member(path, "json", lambda data: member)
    reseal(copy)
    problems = found(verify(copy))
    assert [(f, k) for f, k, _ in problems] == [(path.name, key)] and problems[0][2].startswith(expected)
    result = CliRunner().invoke(app, ["verify", str(copy)])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)  # exit 1, no exception
    assert "Traceback" not in result.output and key in result.output


def test_verify_json_output(good, copy):
    ok = CliRunner().invoke(app, ["verify", str(good), "--json"])
    assert ok.exit_code == 0
    assert json.loads(ok.stdout) | {"shards": 0, "samples": 0, "pairs": 0} == {
        "folder": str(good), "ok": True, "shards": 0, "samples": 0, "pairs": 0, "problems": []}
    (copy / "notes.txt").write_text("mine")
    bad = CliRunner().invoke(app, ["verify", str(copy), "--json"])
    assert bad.exit_code == 1
    result = json.loads(bad.stdout)
    assert result["ok"] is False and result["problems"] == [{
        "file": "notes.txt", "key": None, "message": "stray file: not part of the set; a shard set holds only what "
        "play shard writes", "fix": f"move {copy / 'notes.txt'} out of {copy}, or delete it"}]


@pytest.mark.parametrize("edit, expected", [
    (lambda m: "[" * 200_000, "cannot read"),
    (lambda m: m | {"shards": [m["shards"][0] | {"name": "../elsewhere.tar"}, *m["shards"][1:]]},
     "shards[0].name '../elsewhere.tar' is not a plain *.tar file name"),
    (lambda m: m | {"splits": {"train": 3}}, "'splits' must be an object keyed by train, val, test"),
])
def test_a_damaged_manifest_is_one_problem_without_a_traceback(copy, edit, expected):
    edited = edit(read_manifest(copy))
    (copy / fmt.MANIFEST_FILE).write_text(edited if isinstance(edited, str) else json.dumps(edited))
    ((file, key, message),) = found(verify(copy))
    assert (file, key) == (fmt.MANIFEST_FILE, None) and message.startswith(expected)


def test_a_deleted_index_is_named(copy):
    (copy / fmt.INDEX_FILE).unlink()
    assert found(verify(copy)) == [(fmt.INDEX_FILE, None, "missing")]
