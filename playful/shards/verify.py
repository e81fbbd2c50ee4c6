"""``play verify``: re-read a shard set and check everything its manifest promises.

    from playful.shards.verify import verify
    report = verify("shards")
    report.ok, [str(p) for p in report.problems], report.as_dict()   # as_dict: what ``--json`` prints

Checks, each problem naming the file (and the sample), what is wrong and the fix:

- the folder holds only what ``play shard`` writes (``format``): the tars that
  manifest.json lists, index.parquet, manifest.json, README.md and one wids index
  per split; anything else is a stray;
- manifest.json: format, version and structure;
- per shard: sha256, byte size and counts against the manifest; the tar reads to
  its end marker; member names are ``<key>.<ext>`` with dot-free keys, a key's
  members adjacent, keys unique, exactly a jpg and a json per key; a JSON member
  at most ``stream.MAX_JSON_BYTES`` (larger ones are never read); JPEGs whole
  (end marker FF D9) and decoding by the readers' own rule; JSON that parses and
  matches ``format.SAMPLE_FIELDS`` with finite numbers; key, split, offset and
  partner as the format defines them; every anchor's partner in the same shard;
- index.parquet: sha256 against the manifest, schema, and every row equal to its
  sample's JSON, in tar order;
- each ``<split>.wids.json``: the wids-shard-index-v1 of its split, with each
  tar's member count and byte size;
- the manifest's splits, per-recording samples and train action count, mean and
  std, recomputed from the tars.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from itertools import groupby
from operator import itemgetter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from playful.shards import format as fmt
from playful.shards.manifest import Tally, file_sha256, wids_index
from playful.shards.stream import is_finite, short_repr
from playful.shards.tarcheck import check_sample, is_json, read_samples
from playful.shards.writer import ShardInfo

INDEX_FIELDS = [f.name for f in fmt.INDEX_SCHEMA if f.name != "shard"]
STAT_TOLERANCE = 1e-9  # relative: the recomputation merges the same batches in the same order


@dataclass(frozen=True)
class Problem:
    """One thing wrong: the file in the shard folder, the sample key (if any), what, and the fix."""

    file: str
    key: str | None
    message: str
    fix: str = ""

    def __str__(self) -> str:
        return f"{self.file}{':' + self.key if self.key else ''}: {self.message}"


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

    def as_dict(self) -> dict:
        return {"folder": self.folder, "ok": self.ok, "shards": self.shards, "samples": self.samples,
                "pairs": self.pairs, "problems": [asdict(p) for p in self.problems]}


@dataclass
class _Run:
    """What the checks share: the folder, the report, the rebuild advice."""

    folder: Path
    report: VerifyReport
    rebuild: str

    def add(self, file: str, message: str, key: str | None = None, fix: str | None = None) -> None:
        self.report.problems.append(Problem(file, key, message, self.rebuild if fix is None else fix))


def verify(folder: Path) -> VerifyReport:
    """Check the shard set in ``folder`` against its manifest; problems are collected, never raised."""
    folder = Path(folder)
    report = VerifyReport(str(folder))
    manifest = read_manifest(folder, report)
    if manifest is None:
        return report
    run = _Run(folder, report, rebuild_advice(folder, manifest))
    check_folder(run, manifest)
    index = IndexRows(folder / fmt.INDEX_FILE, manifest["index"]["sha256"], run)
    tally, infos, complete = Tally(), {}, True
    for entry in manifest["shards"]:
        report.shards += 1
        info, metas, clean = check_shard(run, entry, index.take(entry["name"]), manifest["options"]["offset"])
        complete &= clean
        if info is not None:
            infos[info.name] = info
            tally.add(info, metas)
    index.finish()
    check_wids(run, manifest, infos)
    if complete:  # totals over damaged shards would only repeat the problems above
        check_totals(run, manifest, tally)
    return report


# ---- manifest.json and the folder ----------------------------------------------------------------


def read_manifest(folder: Path, report: VerifyReport) -> dict | None:
    """manifest.json, or None with the problem reported."""
    name, again = fmt.MANIFEST_FILE, "copy the set again, or rebuild it with play shard CATALOG --out FOLDER"
    try:
        manifest = json.loads((folder / name).read_text())
    except (OSError, ValueError, RecursionError) as err:
        report.problems.append(Problem(name, None, f"cannot read {folder / name}: {short_repr(err)}", again))
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != fmt.FORMAT:
        report.problems.append(Problem(name, None, f"not a {fmt.FORMAT} manifest", again))
        return None
    if manifest.get("format_version") != fmt.FORMAT_VERSION:
        report.problems.append(Problem(name, None, f"format {manifest.get('format')!r} version "
                                       f"{short_repr(manifest.get('format_version'))}; this playful reads "
                                       f"{fmt.FORMAT} {fmt.FORMAT_VERSION}", rebuild_advice(folder, manifest)))
        return None
    problem = shape_problem(manifest)
    if problem:
        report.problems.append(Problem(name, None, problem, again))
        return None
    return manifest


def rebuild_advice(folder: Path, manifest: dict) -> str:
    """The fix for a set that does not match its manifest: the command that rebuilds it."""
    catalog = manifest.get("catalog")
    path = catalog.get("path") if isinstance(catalog, dict) and isinstance(catalog.get("path"), str) else "CATALOG"
    return f"rebuild the set: play shard {path} --out {folder} --overwrite"


def shape_problem(m: dict) -> str | None:
    """What makes the manifest unusable for the checks, or None."""
    if not isinstance(m.get("shards"), list) or not all(isinstance(e, dict) for e in m["shards"]):
        return "'shards' must be a list of objects"
    for i, e in enumerate(m["shards"]):
        name = e.get("name")
        if not isinstance(name, str) or Path(name).name != name or not name.endswith(".tar"):
            return f"shards[{i}].name {short_repr(name)} is not a plain *.tar file name"
        if e.get("split") not in fmt.SPLITS or not isinstance(e.get("sha256"), str):
            return f"shards[{i}] ({name}) needs a split ({', '.join(fmt.SPLITS)}) and a sha256"
        if not all(is_json(e.get(k), "integer") for k in ("samples", "context_samples", "bytes")):
            return f"shards[{i}] ({name}): samples, context_samples and bytes must be integers"
    if len({e["name"] for e in m["shards"]}) != len(m["shards"]):
        return "'shards' names a tar twice"
    if not isinstance(m.get("index"), dict) or not isinstance(m["index"].get("sha256"), str):
        return "'index' must be an object with a sha256"
    splits = m.get("splits")
    if (not isinstance(splits, dict) or not set(splits) <= set(fmt.SPLITS)
            or not all(isinstance(v, dict) for v in splits.values())):
        return f"'splits' must be an object keyed by {', '.join(fmt.SPLITS)}"
    if not isinstance(m.get("recordings"), list) or not all(isinstance(r, dict) for r in m["recordings"]):
        return "'recordings' must be a list of objects"
    if not isinstance(m.get("options"), dict) or not is_json(m["options"].get("offset"), "integer"):
        return "'options' must be an object with an integer offset"
    return None


def check_folder(run: _Run, manifest: dict) -> None:
    """Strays (anything play shard did not write) and a missing card."""
    written = ({e["name"] for e in manifest["shards"]} | {fmt.INDEX_FILE, fmt.MANIFEST_FILE, fmt.CARD_FILE}
               | {fmt.WIDS_PATTERN.format(split=s) for s in manifest["splits"]})
    for path in sorted(run.folder.iterdir()):
        if path.name not in written:
            what = "a tar that manifest.json does not list" if path.name.endswith(".tar") else "not part of the set"
            run.add(path.name, f"stray {'folder' if path.is_dir() else 'file'}: {what}; a shard set holds only "
                    "what play shard writes", fix=f"move {path} out of {run.folder}, or delete it")
    if not (run.folder / fmt.CARD_FILE).is_file():
        run.add(fmt.CARD_FILE, "missing: the dataset card")


# ---- index.parquet -------------------------------------------------------------------------------


class IndexRows:
    """index.parquet, checked, then read along the manifest's shard order one shard's rows at a time."""

    def __init__(self, path: Path, sha256: str, run: _Run):
        self.run, self._groups = run, None
        if not path.is_file():
            run.add(path.name, "missing")
            return
        try:
            if file_sha256(path) != sha256:
                run.add(path.name, "sha256 differs from manifest.json's index.sha256 (the file changed or is corrupt)")
            pf = pq.ParquetFile(path)
            columns = [(f.name, f.type) for f in pf.schema_arrow]
        except (OSError, pa.ArrowException) as err:
            run.add(path.name, f"unreadable: {short_repr(err)}")
            return
        if columns != [(f.name, f.type) for f in fmt.INDEX_SCHEMA]:
            run.add(path.name, f"columns {[n for n, _ in columns]} are not format.INDEX_SCHEMA's")
            return
        rows = (row for batch in pf.iter_batches(batch_size=8192) for row in batch.to_pylist())
        self._groups = groupby(rows, key=itemgetter("shard"))

    def take(self, shard: str) -> list[dict] | None:
        """The rows of ``shard``, which must come next; None once the index is unusable."""
        if self._groups is None:
            return None
        try:
            name, rows = next(self._groups, (None, iter(())))
            rows = list(rows)
        except (OSError, pa.ArrowException) as err:
            return self._stop(f"unreadable: {short_repr(err)}")
        if name is None:
            return self._stop(f"has no rows for {shard}")
        if name != shard:
            return self._stop(f"rows of {name} come where manifest.json lists {shard}")
        return rows

    def finish(self) -> None:
        if self._groups is not None and next(self._groups, None) is not None:
            self._stop("has rows after those of the last shard manifest.json lists")

    def _stop(self, message: str) -> None:
        self.run.add(fmt.INDEX_FILE, message)
        self._groups = None
        return None


def compare_index(run: _Run, shard: str, rows: list[dict], samples: list[tuple[str, dict | None]]) -> None:
    """Every index row equals the INDEX_FIELDS of its sample's JSON, in tar order."""
    if [r["key"] for r in rows] != [key for key, _ in samples]:
        run.add(fmt.INDEX_FILE, f"the keys of its {len(rows)} rows for {shard} differ from the "
                f"{len(samples)} samples of the tar, in order")
        return
    bad = [(row["key"], f, row[f], meta[f]) for row, (_, meta) in zip(rows, samples) if meta is not None
           for f in INDEX_FIELDS if row[f] != meta.get(f, row[f])]
    if bad:
        key, name, got, want = bad[0]
        rows_bad = len({b[0] for b in bad})
        run.add(fmt.INDEX_FILE, f"{rows_bad} of its {len(rows)} rows for {shard} differ from the tar's JSON "
                f"(first: {name} is {short_repr(got)} in the index, {short_repr(want)} in the tar)", key=key)


# ---- one shard -----------------------------------------------------------------------------------


def check_shard(run: _Run, entry: dict, rows: list[dict] | None,
                offset: int) -> tuple[ShardInfo | None, list[dict], bool]:
    """(what the tar really holds, its usable metas, whether it was clean) for one manifest entry."""
    name, path = entry["name"], run.folder / entry["name"]
    if not path.is_file():
        run.add(name, "missing", fix=f"copy {name} again from where the set came from, or {run.rebuild}")
        return None, [], False
    try:
        sha256, size = file_sha256(path), path.stat().st_size
    except OSError as err:
        run.add(name, f"unreadable: {err}", fix=f"make {path} readable, or {run.rebuild}")
        return None, [], False
    if sha256 != entry["sha256"]:
        run.add(name, "sha256 differs from manifest.json (the file changed or is corrupt)")
    if size != entry["bytes"]:
        run.add(name, f"{size} bytes, manifest.json says {entry['bytes']}")
    samples, problems = read_samples(path)
    checked = [(s["key"], *check_sample(s, entry["split"], offset)) for s in samples]
    problems += [(key, message) for key, _, messages in checked for message in messages]
    for key, message in problems:
        run.add(name, message, key=key)
    metas = {key: meta for key, meta, _ in checked}
    context = check_counts_and_pairs(run, entry, metas, len(samples))
    if rows is not None:
        compare_index(run, name, rows, [(key, meta) for key, meta, _ in checked])
    info = ShardInfo(name, entry["split"], sha256, len(samples) - context, context, size)
    return info, [m for m in metas.values() if m is not None], not problems


def check_counts_and_pairs(run: _Run, entry: dict, metas: dict[str, dict | None], n: int) -> int:
    """Counts against the manifest entry, and every anchor's partner in the shard; returns the context count."""
    name = entry["name"]
    context = sum(bool(m and m["is_context"]) for m in metas.values())
    if (n - context, context) != (entry["samples"], entry["context_samples"]):
        run.add(name, f"{n - context} samples + {context} context, manifest.json says "
                f"{entry['samples']} + {entry['context_samples']}")
    for key, meta in metas.items():
        if meta is not None and meta["partner"] is not None:
            run.report.pairs += 1
            if meta["partner"] not in metas:
                run.add(name, f"partner {meta['partner']} is not in this shard", key=key)
    run.report.samples += n - context
    return context


# ---- what the manifest and the wids indexes say about the tars -----------------------------------


def check_wids(run: _Run, manifest: dict, infos: dict[str, ShardInfo]) -> None:
    """Each split's wids index: what ``manifest.wids_index`` makes of the tars as they are."""
    actual = [{"name": e["name"], "split": e["split"], "samples": infos[e["name"]].samples,
               "context_samples": infos[e["name"]].context_samples, "bytes": infos[e["name"]].bytes}
              if e["name"] in infos else e for e in manifest["shards"]]
    for split in manifest["splits"]:
        name = fmt.WIDS_PATTERN.format(split=split)
        try:
            got = json.loads((run.folder / name).read_text())
        except FileNotFoundError:
            run.add(name, f"missing: wids.ShardListDataset reads the {split} split through it")
            continue
        except (OSError, ValueError, RecursionError) as err:
            run.add(name, f"does not parse: {short_repr(err)}")
            continue
        want = wids_index(split, actual)
        if got == want:
            continue
        if not isinstance(got, dict) or {k: v for k, v in got.items() if k != "shardlist"} != {
                k: v for k, v in want.items() if k != "shardlist"}:
            run.add(name, f"is not the {fmt.WIDS_FORMAT} index of split {split}")
            continue
        if not isinstance(got.get("shardlist"), list):
            run.add(name, "its shardlist is not a list")
            continue
        listed = {e.get("url"): e for e in got["shardlist"] if isinstance(e, dict)}
        for entry in want["shardlist"]:
            there = listed.get(entry["url"])
            if there != entry:
                run.add(name, f"its entry for {entry['url']} is {short_repr(there)}, the tar gives {entry}")
        extra = [u for u in listed if u not in {e['url'] for e in want['shardlist']}]
        if extra or len(got["shardlist"]) != len(want["shardlist"]):
            run.add(name, f"its shardlist is not the {split} tars of manifest.json in order (extra: {extra[:3]})")


def check_totals(run: _Run, manifest: dict, tally: Tally) -> None:
    """The manifest's splits, recordings and train action statistics against those of the tars."""
    want = {name: s.to_dict() for name, s in tally.splits().items()}
    for split in sorted(set(manifest["splits"]) | set(want)):
        got_s, want_s = manifest["splits"].get(split) or {}, want.get(split) or {}
        for k in sorted(set(got_s) | set(want_s)):
            if got_s.get(k) != want_s.get(k):
                run.add(fmt.MANIFEST_FILE, f"splits.{split}.{k} is {short_repr(got_s.get(k))}, "
                        f"the tars give {short_repr(want_s.get(k))}")
    listed = {r.get("id"): {k: v for k, v in r.items() if k != "id"} for r in manifest["recordings"]}
    for rid in sorted(set(listed) | set(tally.recordings), key=str):
        got_r, want_r = listed.get(rid), tally.recordings.get(rid)
        if got_r != want_r:
            diff = {k: (got_r.get(k), want_r.get(k)) for k in sorted(set(got_r) | set(want_r))
                    if got_r.get(k) != want_r.get(k)} if got_r and want_r else None
            run.add(fmt.MANIFEST_FILE, f"recording {rid}: " + (
                "not in the tars" if want_r is None else "missing from 'recordings'" if got_r is None else
                ", ".join(f"{k} is {short_repr(a)}, the tars give {short_repr(b)}" for k, (a, b) in diff.items())))
    stats = tally.stats.as_dict()
    for k, value in stats.items():
        if not _same_stat(manifest.get(k), value):
            run.add(fmt.MANIFEST_FILE, f"{k} is {short_repr(manifest.get(k))}, the train shards give {value}")


def _same_stat(got, want) -> bool:
    if want is None or isinstance(want, int):
        return got == want and not isinstance(got, bool)
    return (isinstance(got, list) and len(got) == len(want) and all(is_finite(v) for v in got)
            and np.allclose(got, want, rtol=STAT_TOLERANCE, atol=STAT_TOLERANCE))
