"""GoPro's camera formats, usable on their own: the GPMF KLV codec, the gpmd track and the camera axes.

``read_telemetry(path)`` gives one scaled, axis-transformed series per sensor (ACCL, GYRO,
CORI, GRAV, ...), as GoPro's reference parser does; ``gpmd_writer`` writes such series back
into an MP4 beside a video stream. ``camera_axes`` maps GoPro's sensor axes into the OpenCV
camera frame. Ingest reads recordings with it, and synth writes its GoPro-like files with it.
"""

from playful.gopro.gpmf import GPMFError
from playful.gopro.telemetry import SensorSeries, Telemetry, TelemetryFileError, read_telemetry

__all__ = ["GPMFError", "SensorSeries", "Telemetry", "TelemetryFileError", "read_telemetry"]
