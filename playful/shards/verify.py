"""``play verify``: re-read a shard set and check it against its manifest and index.

Checks, per shard: the sha256 against ``manifest.json``; the tar reads to EOF;
member names are ``<key>.<ext>`` with dot-free keys, a key's members adjacent,
keys unique within the shard, the same field set (jpg + json) everywhere;
JPEGs decode; JSON matches ``format.SAMPLE_FIELDS``; the samples are those of
``index.parquet`` and their counts those of the manifest; every anchor's
partner is in the same shard. Each problem names the shard and the sample.
"""

from __future__ import annotations

import json
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq

from playful.shards import format as fmt
from playful.shards.manifest import file_sha256

JSON_TYPES = {"string": str, "integer": int, "number": (int, float), "boolean": bool, "array": list,
              "null": type(None)}
FIELDS = ("jpg", "json")


@dataclass(frozen=True)
class Problem:
    shard: str
    key: str | None
    message: str

    def __str__(self) -> str:
        return f"{self.shard}{':' + self.key if self.key else ''}: {self.message}"


@dataclass
class VerifyReport:
    folder: str
    shards: int = 0
    samples: int = 0
    pairs: int = 0
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def verify(folder: Path) -> VerifyReport:
    """Check every shard of the set in ``folder``; problems are collected, never raised."""
    folder = Path(folder)
    report = VerifyReport(str(folder))
    try:
        manifest = json.loads((folder / fmt.MANIFEST_FILE).read_text())
        index = pq.read_table(folder / fmt.INDEX_FILE, columns=["key", "shard", "partner", "is_context"]).to_pydict()
    except (OSError, ValueError) as err:
        report.problems.append(Problem(fmt.MANIFEST_FILE, None, f"cannot read the manifest or index: {err}"))
        return report
    if manifest.get("format") != fmt.FORMAT or manifest.get("format_version") != fmt.FORMAT_VERSION:
        report.problems.append(Problem(fmt.MANIFEST_FILE, None, f"format {manifest.get('format')!r} version "
                                       f"{manifest.get('format_version')!r}; this playful reads {fmt.FORMAT} {fmt.FORMAT_VERSION}"
                                       " (rebuild it: play shard CATALOG --out FOLDER --overwrite)"))
        return report
    expected: dict[str, list[int]] = {}
    for i, shard in enumerate(index["shard"]):
        expected.setdefault(shard, []).append(i)
    for entry in manifest.get("shards", []):
        report.shards += 1
        rows = [(index["key"][i], index["partner"][i], index["is_context"][i]) for i in expected.pop(entry["name"], [])]
        report.problems += check_shard(folder / entry["name"], entry, rows, report)
    for name in expected:
        report.problems.append(Problem(name, None, "in index.parquet but not in manifest.json"))
    return report


def check_shard(path: Path, entry: dict, rows: list[tuple], report: VerifyReport) -> list[Problem]:
    name = path.name
    if not path.is_file():
        return [Problem(name, None, "missing")]
    problems = []
    if file_sha256(path) != entry.get("sha256"):
        problems.append(Problem(name, None, "sha256 differs from manifest.json (the file changed or is corrupt)"))
    samples, read_problems = read_samples(path)
    problems += read_problems
    keys = [s["key"] for s in samples]
    metas = {}
    for s in samples:
        meta, sample_problems = check_sample(name, s)
        problems += sample_problems
        metas[s["key"]] = meta
    context = sum(bool(m and m.get("is_context")) for m in metas.values())
    if (len(keys) - context, context) != (entry.get("samples"), entry.get("context_samples")):
        problems.append(Problem(name, None, f"{len(keys) - context} samples + {context} context, manifest says "
                                f"{entry.get('samples')} + {entry.get('context_samples')}"))
    if keys != [r[0] for r in rows]:
        problems.append(Problem(name, None, "samples differ from index.parquet's rows for this shard"))
    for key, meta in metas.items():
        partner = meta.get("partner") if meta else None
        if partner is not None:
            report.pairs += 1
            if partner not in metas:
                problems.append(Problem(name, key, f"partner {partner} is not in this shard"))
    report.samples += len(keys) - context
    return problems


def read_samples(path: Path) -> tuple[list[dict], list[Problem]]:
    """Group the tar's members into samples, reading to EOF; structural problems are reported."""
    samples: list[dict] = []
    problems: list[Problem] = []
    seen: set[str] = set()
    try:
        for key, ext, data in members(path):
            if "." in key or not key:
                problems.append(Problem(path.name, key, f"member {key}.{ext}: keys may not contain dots"))
                continue
            if not samples or samples[-1]["key"] != key:
                if key in seen:
                    problems.append(Problem(path.name, key, "key repeated or its members not adjacent"))
                seen.add(key)
                samples.append({"key": key})
            samples[-1][ext] = data
    except (tarfile.TarError, OSError, EOFError) as err:
        problems.append(Problem(path.name, samples[-1]["key"] if samples else None,
                                f"the tar does not read to its end: {err}"))
    for s in samples:
        if sorted(k for k in s if k != "key") != sorted(FIELDS):
            problems.append(Problem(path.name, s["key"], f"fields {sorted(k for k in s if k != 'key')}, "
                                    f"expected {list(FIELDS)}"))
    return samples, problems


def members(path: Path) -> Iterator[tuple[str, str, bytes]]:
    """(key, extension, bytes) per file member; the key ends at the first dot of the base name.

    tarfile takes a missing end as the end, so truncation is checked here: every
    member must be whole, and the end-of-archive marker (two zero blocks) present.
    """
    with open(path, "rb") as f, tarfile.open(fileobj=f, mode="r|") as tar:
        for info in tar:
            if not info.isfile():
                continue
            base = info.name.rsplit("/", 1)[-1]
            key, _, ext = base.partition(".")
            if "." in ext and ext.rsplit(".", 1)[-1] in FIELDS:
                key, ext = base.rsplit(".", 1)[0], ext.rsplit(".", 1)[-1]  # report the dotted key whole
            data = tar.extractfile(info).read()
            if len(data) != info.size:
                raise EOFError(f"member {info.name} is cut short ({len(data)} of {info.size} bytes)")
            yield key, ext, data
        end = tar.offset
    with open(path, "rb") as f:
        f.seek(end)
        tail = f.read()
    if len(tail) < 1024 or tail[:1024].strip(b"\0"):
        raise EOFError("no end-of-archive marker after the last member: the file is truncated")


def check_sample(shard: str, sample: dict) -> tuple[dict | None, list[Problem]]:
    problems = []
    key = sample["key"]
    if "jpg" in sample and cv2.imdecode(np.frombuffer(sample["jpg"], np.uint8), cv2.IMREAD_COLOR) is None:
        problems.append(Problem(shard, key, "the JPEG does not decode"))
    if "json" not in sample:
        return None, problems  # read_samples reports the missing member
    try:
        meta = json.loads(sample["json"])
    except ValueError as err:
        return None, problems + [Problem(shard, key, f"the JSON does not parse: {err}")]
    if not isinstance(meta, dict):  # a JSON null, number or list would crash the checks below
        return None, problems + [Problem(shard, key, f"the JSON is not an object: {meta!r:.60}")]
    if set(meta) != set(fmt.SAMPLE_FIELDS):
        problems.append(Problem(shard, key, f"JSON fields differ from the schema: missing "
                                f"{sorted(set(fmt.SAMPLE_FIELDS) - set(meta))}, extra {sorted(set(meta) - set(fmt.SAMPLE_FIELDS))}"))
    for name, types in fmt.SAMPLE_FIELDS.items():
        if name in meta and not any(_is(meta[name], t) for t in types):
            problems.append(Problem(shard, key, f"JSON field {name}={meta[name]!r} is not {' or '.join(types)}"))
    if meta.get("key") != key:
        problems.append(Problem(shard, key, f"JSON key {meta.get('key')!r} differs from the member name"))
    return meta, problems


def _is(value, json_type: str) -> bool:
    if json_type in ("integer", "number") and isinstance(value, bool):
        return False
    return isinstance(value, JSON_TYPES[json_type])
