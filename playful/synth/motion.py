"""Synthetic recordings: :func:`make_episode` and the registry of episode kinds.

Each kind is a motion generator ``(scene, *, seconds, rng) -> (script, duration)``
that keys a :class:`~playful.synth.trajectory.Script`: *play* (``play.play_script``),
*push* and *stack* (``tasks``). :func:`~playful.synth.trajectory.realise` samples
the script as an :class:`Episode`.

    ep = make_episode(scene, "play", seconds=60, fps=10, rng=np.random.default_rng(0))
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from playful.synth import tasks
from playful.synth.play import play_script
from playful.synth.scene import Scene
from playful.synth.trajectory import Episode, Script, realise

__all__ = ["GENERATORS", "Episode", "MotionGenerator", "make_episode"]

MotionGenerator = Callable[..., tuple[Script, float]]  # (scene, *, seconds, rng) -> (script, duration)
GENERATORS: dict[str, MotionGenerator] = {
    "play": play_script, "push": tasks.push_script, "stack": tasks.stack_script}


def make_episode(scene: Scene, kind: str, *, seconds: float, fps: float, rng: np.random.Generator,
                 imu_rate: float = 200.0) -> Episode:
    """One synthetic recording of ``kind`` ("play", "push" or "stack") in ``scene``.

    Play lasts exactly ``seconds``. A push or stack demonstration lasts as long as
    the task needs (about 3-8 s); when that exceeds ``seconds`` it is played up to
    2x faster to fit, so its duration is at most max(seconds, half the need).
    Deterministic given ``rng``.
    """
    if kind not in GENERATORS:
        raise ValueError(f"unknown episode kind {kind!r}; valid: {', '.join(GENERATORS)}")
    for name, value in (("seconds", seconds), ("fps", fps), ("imu_rate", imu_rate)):
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    script, duration = GENERATORS[kind](scene, seconds=seconds, rng=rng)
    return realise(scene, script, duration=duration, fps=fps, imu_rate=imu_rate, rng=rng)
