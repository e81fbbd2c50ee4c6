"""Video ingest: discovery, PyAV decoding, GoPro GPMF telemetry, poses and the frame catalog."""
