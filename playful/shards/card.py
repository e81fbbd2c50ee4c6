"""The dataset card (README.md) of a shard set, rendered from its manifest alone.

The card is for the people in other labs who get the folder: what the data is,
how it was made, its conventions, and a plain-``webdataset`` recipe. The recipe
is a constant here; ``recipe_code`` pulls it back out of a written card so a test
can run exactly what readers will copy.
"""

from __future__ import annotations

import re

from . import format as fmt

MAX_RECORDINGS_LISTED = 50  # beyond this the card points to manifest.json

FIELD_DOCS = {
    "key": "`<recording>_<frame:06d>`, also the tar member stem; a context copy keeps its home sample's key",
    "recording": "recording id in the source catalog (content hash of the video chapters)",
    "recording_name": "first video chapter's stem, e.g. `GX010001`",
    "env": "environment tag", "task": "task tag (`play`, `push`, ...)", "split": "`train`, `val` or `test`",
    "frame_index": "kept-frame index in the recording (0, 1, ...)",
    "time": "seconds from the recording start, from presentation timestamps",
    "pose": "`[tx, ty, tz, qx, qy, qz, qw]` camera-to-world `T_wc`, pose-file units; null when not valid",
    "pose_valid": "the pose is known",
    "pose_segment": "visual odometry only: the stretch between re-initialisations the pose belongs to; poses of "
                    "two segments are not comparable (origin, rotation and scale differ); null otherwise",
    "action": "translation of `inv(T_wc[t]) @ T_wc[t+1]` (next kept frame) in camera t, normalised per "
              "recording (run-max: divided by a robust largest step, the 98th percentile of moving steps); "
              "null when not valid",
    "raw_action": "the same translation, unnormalised, in pose-file units",
    "rot_delta": "rotation vector (radians) of the same relative pose",
    "action_valid": "this frame and the next kept frame both have valid poses, in the same pose segment",
    "gripper": "finger opening, 0 closed ... 1 open; null when unknown",
    "partner": "key of frame `t + offset` of the same selected segment when this sample is an anchor, else null",
    "offset": "the pair offset in kept frames",
    "is_context": "a copy of a frame whose home is the next shard, there so that pairs form within a shard; "
                  "never an anchor nor a BC sample",
}

RECIPE = '''\
import glob, json, webdataset as wds
pairs, bc = [], []  # (anchor JPEG, partner JPEG) and (JPEG, action), JPEGs as bytes
for url in sorted(glob.glob("train-*.tar")):  # run in this folder; a shard is self-contained
    shard = {s["__key__"]: (s["jpg"], json.loads(s["json"])) for s in wds.WebDataset(url, shardshuffle=False)}
    pairs += [(jpg, shard[m["partner"]][0]) for jpg, m in shard.values() if m["partner"]]
    bc += [(jpg, m["action"]) for jpg, m in shard.values() if m["action_valid"] and not m["is_context"]]
'''

CONVENTIONS = """\
* Camera frame: OpenCV, x right, y down, z forward. Poses are camera-to-world `T_wc`.
* Quaternions are stored `qx qy qz qw` (scalar last, as in TUM files).
* Units: times in seconds; translations in the pose source's units (metres for
  the synthetic world); rotations in radians; images are the catalog's JPEGs, not
  re-encoded, resized to `size` pixels on the short side.
* Action of frame t: translation of `inv(T_wc[t]) @ T_wc[t+1]`, the next kept frame,
  expressed in camera t's frame, computed from camera centres. `action` is normalised
  per recording (run-max: divided by the 98th percentile of its moving step lengths); `raw_action` is not.
* Pairs: frame t is an anchor when frame t + offset is in the same selected segment;
  its `partner` is that frame's key and lies in the same shard (as a context copy
  where the recording continues in the next shard).
* Keys are unique within a shard; across shards only context copies repeat a key.
  Skip `is_context` samples when counting or sampling frames.
"""


def recipe_code(card_text: str) -> str:
    """The first ```python block of a card."""
    match = re.search(r"```python\n(.*?)```", card_text, re.DOTALL)
    if not match:
        raise ValueError("the card has no ```python block")
    return match.group(1)


def _table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def _vec(values) -> str:
    return "n/a" if values is None else "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def _settings(settings: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(settings.items())) or "unknown"


def _front_matter(m: dict) -> list[str]:
    return ["---", f"license: {m['options']['license']}", f"pretty_name: playful {m['options']['task']} shards",
            "tags: [robotics, self-supervised-learning, webdataset, egocentric-video]", "---", ""]


def _origin(m: dict) -> list[str]:
    o, c = m["options"], m["catalog"]
    about = (f"Frames of {o['task']!r} recordings (handheld GoPro video of people playing with a "
             "reacher-grabber), with camera poses, actions and (t, t + offset) pair indices, as WebDataset "
             f"tar shards. Made by `play shard` of playful {m['software_version']} (format `{m['format']}` "
             f"version {m['format_version']}) from catalog `{c['path']}` (fingerprint `{c['fingerprint'][:16]}`, "
             f"{c['recordings']} recordings, settings {_settings(c['settings'])}), after Young, Pari, Abbeel "
             "and Pinto, *Playful Interactions for Representation Learning* (2021).")
    lines = ["# playful shard set", "", about, "", f"License: {o['license']}.", "", "## Options", ""]
    return lines + _table(["option", "value"], [[k, f"`{v}`"] for k, v in sorted(o.items())]) + [""]


def _counts(m: dict) -> list[str]:
    rows = [[sp, s["shards"], s["samples"], s["context_samples"], s["pairs"], f"{s['bytes'] / 1e6:.1f}",
             s["recordings"], ", ".join(f"{e} ({n})" for e, n in s["envs"].items())]
            for sp, s in m["splits"].items()]
    header = ["split", "shards", "samples", "context", "pairs", "MB", "recordings", "envs (recordings)"]
    lines = ["## Splits", "", *_table(header, rows)]
    recs = m["recordings"]
    listed = [[r["id"], r["name"], r["env"], r["task"], r["split"], r["samples"]] for r in recs[:MAX_RECORDINGS_LISTED]]
    lines += ["", "## Recordings", "", *_table(["id", "name", "env", "task", "split", "samples"], listed)]
    if len(recs) > MAX_RECORDINGS_LISTED:
        lines.append(f"\n... and {len(recs) - MAX_RECORDINGS_LISTED} more in manifest.json.")
    return lines + [""]


def _fields(m: dict) -> list[str]:
    rows = [[f"`{k}`", " or ".join(t), FIELD_DOCS[k]] for k, t in fmt.SAMPLE_FIELDS.items()]
    intro = "Each sample is `<key>.jpg` (JPEG bytes) and `<key>.json` with every field below (null where unknown):"
    return ["## Samples", "", intro, "", *_table(["field", "JSON type", "meaning"], rows),
            "", "## Conventions", "", CONVENTIONS]


def _stats(m: dict) -> list[str]:
    text = (f"Over the {m['action_count']} valid, non-context train samples (population std): "
            f"`action` mean {_vec(m['action_mean'])}, std {_vec(m['action_std'])}. "
            "For behaviour cloning use `(action - mean) / std`; the values are also in manifest.json.")
    return ["## Normalisation", "", text, ""]


def _usage(m: dict) -> list[str]:
    splits = ", ".join(f"`{fmt.WIDS_PATTERN.format(split=s)}`" for s in m["splits"])
    access = (f"Random access: `wids.ShardListDataset(\"train.wids.json\")` ({splits}; `nsamples` counts "
              "context copies too). `index.parquet` has one row per sample, context rows included; "
              "`manifest.json` has each shard's sha256.")
    return ["## Reading", "", "With plain `webdataset`, pairs and BC samples of the train split:", "",
            "```python", RECIPE.rstrip(), "```", "", access, ""]


def _citation() -> list[str]:
    return ["## Citation", "", "```bibtex", "@misc{young2021playful,",
            "  title  = {Playful Interactions for Representation Learning},",
            "  author = {Young, Sarah and Pari, Jyothish and Abbeel, Pieter and Pinto, Lerrel},",
            "  year   = {2021},", "  note   = {https://sarahisyoung.github.io/play.html}", "}", "```", ""]


def render_card(manifest: dict) -> str:
    """README.md text for a shard set; deterministic in the manifest."""
    parts = [_front_matter, _origin, _counts, _fields, _stats, _usage]
    lines = [line for part in parts for line in part(manifest)] + _citation()
    return "\n".join(lines)
