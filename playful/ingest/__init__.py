"""Video ingest: discovery, PyAV decoding, GoPro GPMF telemetry, poses and the frame catalog.

``ingest(IngestConfig(videos=..., out=...))`` turns a folder tree of recordings
into a Parquet frame catalog (see FORMAT.md).
"""

from playful.ingest.config import IngestConfig

__all__ = ["IngestConfig", "IngestSummary", "ingest"]


def __getattr__(name: str):
    # Lazy, so that importing the telemetry codec does not pull in the whole pipeline.
    if name in ("ingest", "IngestSummary"):
        from playful.ingest import runner

        return getattr(runner, name)
    raise AttributeError(f"module 'playful.ingest' has no attribute {name!r}")
