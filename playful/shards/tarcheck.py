"""One shard tar re-read for ``play verify``: members, samples, and each sample's JPEG and JSON.

Everything here returns issues as ``(key, message)``; ``verify`` names the file
and adds the fix. Members are read by the readers' limits (``stream``): a JSON
member over ``MAX_JSON_BYTES`` or any other over ``MAX_MEMBER_BYTES`` is
reported, never read; members of other extensions are never read.
"""

from __future__ import annotations

import json
import tarfile
from collections.abc import Iterator
from pathlib import Path

from playful.shards import format as fmt
from playful.shards.stream import MAX_JSON_BYTES, MAX_MEMBER_BYTES, decode_jpeg, is_finite, short_repr

JSON_TYPES = {"string": str, "integer": int, "number": (int, float), "boolean": bool, "array": list,
              "null": type(None)}
FIELDS = ("jpg", "json")
VECTORS = {"pose": 7, "action": 3, "raw_action": 3, "rot_delta": 3}  # JSON arrays of finite numbers
SCALARS = ("time", "gripper")                                         # JSON numbers that must be finite

Issue = tuple[str | None, str]  # (sample key or None, message)


def read_samples(path: Path) -> tuple[list[dict], list[Issue]]:
    """Group the tar's members into samples {"key", "jpg", "json"}, reading to EOF; structural issues."""
    samples: list[dict] = []
    problems: list[Issue] = []
    seen: set[str] = set()
    try:
        for info, key, ext, data in members(path):
            problem = _name_problem(info, key, ext)
            if problem:
                problems.append((key, problem))
                continue
            if not samples or samples[-1]["key"] != key:
                if key in seen:
                    problems.append((key, "key repeated or its members not adjacent"))
                seen.add(key)
                samples.append({"key": key})
            samples[-1][ext] = data
            if data is None and ext in FIELDS:
                limit = MAX_JSON_BYTES if ext == "json" else MAX_MEMBER_BYTES
                problems.append((key, f"the .{ext} member is {info.size} bytes, over the {limit >> 20} MiB limit: "
                                 "readers count the sample as bad without reading it"))
    except (tarfile.TarError, OSError, EOFError) as err:
        problems.append((samples[-1]["key"] if samples else None, f"the tar does not read to its end: {err}"))
    for s in samples:
        if sorted(k for k in s if k != "key") != sorted(FIELDS):
            problems.append((s["key"], f"fields {sorted(k for k in s if k != 'key')}, expected {list(FIELDS)}"))
    return samples, problems


def _name_problem(info: tarfile.TarInfo, key: str, ext: str) -> str | None:
    if not info.isfile():
        return f"member {short_repr(info.name)} is not a regular file: a shard holds only <key>.jpg and <key>.json"
    if "/" in key:
        return f"member {short_repr(info.name)}: names may not contain folders"
    if "." in key or not key:
        return f"member {short_repr(info.name)}: keys may not contain dots"
    return None


def members(path: Path) -> Iterator[tuple[tarfile.TarInfo, str, str, bytes | None]]:
    """(member, key, extension, bytes) per member; the key ends at the first dot of the base name.

    Bytes are None for members left unread: other extensions and types, and jpg/json
    over the readers' limits. tarfile takes a missing end as the end, so truncation is
    checked here: every member must be whole, and the end-of-archive marker (two zero
    blocks) present.
    """
    with open(path, "rb") as f, tarfile.open(fileobj=f, mode="r|") as tar:
        for info in tar:
            tar.members = []  # stream mode keeps every TarInfo otherwise
            folder, _, base = info.name.rpartition("/")
            key, _, ext = base.partition(".")
            if "." in ext and ext.rsplit(".", 1)[-1] in FIELDS:
                key, ext = base.rsplit(".", 1)[0], ext.rsplit(".", 1)[-1]  # report the dotted key whole
            key = f"{folder}/{key}" if folder else key  # webdataset's key keeps the folder
            limit = MAX_JSON_BYTES if ext == "json" else MAX_MEMBER_BYTES
            if not info.isfile() or ext not in FIELDS or info.size > limit:
                yield info, key, ext, None
                continue
            data = tar.extractfile(info).read()
            if len(data) != info.size:
                raise EOFError(f"member {info.name} is cut short ({len(data)} of {info.size} bytes)")
            yield info, key, ext, data
        end = tar.offset
    with open(path, "rb") as f:
        f.seek(end)
        tail = f.read(1024)
    if len(tail) < 1024 or tail.strip(b"\0"):
        raise EOFError("no end-of-archive marker after the last member: the file is truncated")


def check_sample(sample: dict, split: str, offset: int) -> tuple[dict | None, list[str]]:
    """(the JSON if it can be used, problems) of one sample of a ``split`` shard built for ``offset``."""
    key, problems = sample["key"], []
    if sample.get("jpg") is not None and decode_jpeg(sample["jpg"]) is None:  # the readers' own rule
        whole = sample["jpg"].endswith(b"\xff\xd9")
        problems.append("the JPEG does not decode" + (
            "" if whole else ": no end-of-image marker (FF D9), it is cut short") + "; readers drop the sample")
    if sample.get("json") is None:
        return None, problems  # read_samples reports the missing or oversized member
    try:
        meta = json.loads(sample["json"])
    except (ValueError, RecursionError) as err:  # RecursionError: nesting deeper than the parser's stack
        return None, problems + [f"the JSON does not parse ({type(err).__name__}: {str(err):.200}); "
                                 "readers count the sample as bad"]
    if not isinstance(meta, dict):  # a JSON null, number or list would crash the checks below
        return None, problems + [f"the JSON is not an object: {short_repr(meta, 60)}"]
    found = [f"JSON fields differ from the schema: missing {sorted(set(fmt.SAMPLE_FIELDS) - set(meta))}, "
             f"extra {sorted(set(meta) - set(fmt.SAMPLE_FIELDS))}"] if set(meta) != set(fmt.SAMPLE_FIELDS) else []
    found += [f"JSON field {name}={short_repr(meta[name])} is not {' or '.join(types)}"
              for name, types in fmt.SAMPLE_FIELDS.items()
              if name in meta and not any(is_json(meta[name], t) for t in types)]
    found += [] if found else value_problems(meta, key, split, offset)
    return (None if found else meta), problems + found


def value_problems(meta: dict, key: str, split: str, offset: int) -> list[str]:
    """Problems with a well-typed sample JSON's values: finite numbers, and the format's key rules."""
    found = [f"{name} {short_repr(meta[name])} is not {n} finite numbers" for name, n in VECTORS.items()
             if meta[name] is not None and (len(meta[name]) != n or not all(map(is_finite, meta[name])))]
    found += [f"{name} {short_repr(meta[name])} is not finite" for name in SCALARS
              if meta[name] is not None and not is_finite(meta[name])]
    if meta["action_valid"] and meta["action"] is None:
        found.append("action_valid but action is null")
    if meta["key"] != key or key != _key(meta["recording"], meta["frame_index"]):
        found.append(f"JSON key {short_repr(meta['key'])}, member key {key}: both must be "
                     f"<recording>_<frame_index:06d> ({short_repr(meta['recording'], 60)}, {meta['frame_index']})")
    if meta["split"] != split:
        found.append(f"split {short_repr(meta['split'])} in a {split} shard")
    if meta["offset"] != offset:
        found.append(f"offset {meta['offset']}, manifest.json's options say {offset}")
    partner = None if meta["is_context"] else _key(meta["recording"], meta["frame_index"] + offset)
    if meta["partner"] not in (None, partner):
        found.append(f"partner {short_repr(meta['partner'])}, expected {partner} (frame + offset) or null")
    return found


def _key(recording: str, frame_index: int) -> str | None:
    try:
        return fmt.sample_key(recording, frame_index)
    except ValueError:  # a recording id with a dot or slash: no key fits
        return None


def is_json(value, json_type: str) -> bool:
    """``value`` has the JSON type ``json_type`` (``format.SAMPLE_FIELDS`` names); a bool is no number."""
    if json_type in ("integer", "number") and isinstance(value, bool):
        return False
    return isinstance(value, JSON_TYPES[json_type])
