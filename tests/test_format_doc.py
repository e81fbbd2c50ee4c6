"""FORMAT.md and the writers agree: every table there names exactly the fields the code writes."""

from __future__ import annotations

import json
from pathlib import Path

from playful.ingest.catalog import FRAME_SCHEMA, RECORDING_SCHEMA
from playful.shards import format as fmt

FORMAT_MD = Path(__file__).resolve().parents[1] / "FORMAT.md"


def _table(heading: str) -> dict[str, list[str]]:
    """The first table after ``heading``: each name of its first column ('a, b' is two) -> the row's cells."""
    lines = FORMAT_MD.read_text().splitlines()
    start = lines.index(heading)
    rows: dict[str, list[str]] = {}
    for line in lines[start + 1:]:
        if line.startswith("#") or (rows and not line.startswith("|")):
            break
        if not line.startswith("|") or line.startswith("| ---"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        for name in cells[0].split(", "):
            rows[name] = cells[1:]
    header = next(iter(rows))
    rows.pop(header)  # the header row: column / field / key
    return rows


def test_the_catalog_tables_name_every_column():
    assert set(_table("### `recordings.parquet`")) == set(RECORDING_SCHEMA.names)
    assert set(_table("### `frames/<recording_id>.parquet`")) == set(FRAME_SCHEMA.names)


def test_the_sample_json_table_names_every_field_with_its_types():
    table = _table("### The sample's `.json`")
    assert set(table) == set(fmt.SAMPLE_FIELDS)
    for name, types in fmt.SAMPLE_FIELDS.items():
        assert table[name][0] == " or ".join(types), name


def test_the_index_table_names_every_column():
    assert set(_table("### `index.parquet`")) == set(fmt.INDEX_SCHEMA.names)


def test_the_manifest_table_names_every_key_a_written_manifest_has(play_shards):
    manifest = json.loads((play_shards / fmt.MANIFEST_FILE).read_text())
    assert set(_table("### `manifest.json`")) == set(manifest)
    assert manifest["format_version"] == fmt.FORMAT_VERSION
    heading = f"## Shard set (`{fmt.FORMAT}`, version {fmt.FORMAT_VERSION}), written by `play shard`"
    assert heading in FORMAT_MD.read_text().splitlines()
