"""The embedded synthetic GoPro world: play and task recordings with exact ground truth.

``synth(SynthConfig(...))`` writes GoPro-named MP4s with a real gpmd telemetry
track, plus TUM ground-truth trajectories, intrinsics and gripper states.
"""

from playful.synth.config import SynthConfig

__all__ = ["SynthConfig", "SynthSummary", "synth"]


def __getattr__(name: str):
    # Lazy, so that reading the config does not import the renderer and PyAV.
    if name in ("synth", "SynthSummary"):
        from playful.synth import generate

        return getattr(generate, name)
    raise AttributeError(f"module 'playful.synth' has no attribute {name!r}")
