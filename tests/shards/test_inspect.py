"""``play inspect`` of a catalog: a version 1 catalog is summarised like a current one."""

from __future__ import annotations

from playful.shards.inspect import inspect_path, summary_lines
from tests.helpers import v1_catalog


def test_a_v1_catalog_is_summarised(tmp_path):
    summary = inspect_path(v1_catalog(tmp_path))
    assert summary["kind"] == "catalog" and summary["format_version"] == 1
    assert (summary["recordings"], summary["ok"], summary["frames"], summary["duration_s"]) == (3, 2, 20, 4.0)
    assert summary["envs"] == {"kitchen": {"recordings": 1, "frames": 10}, "office": {"recordings": 1, "frames": 10}}
    assert summary["pose_sources"] == {"sidecar:tum": 1, "vo+imu": 1} and summary["with_telemetry"] == 2
    (error,) = summary["errors"]
    assert error["name"] == "GX010009" and "not a readable video file" in error["error"]
    assert summary["action"]["count"] == 18 and summary["settings"]["size"] == 32
    assert summary_lines(summary)[0].startswith(f"catalog {tmp_path / 'catalog-v1'} (format 1, ")
