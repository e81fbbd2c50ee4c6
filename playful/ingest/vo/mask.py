"""The VO grabber mask option (no OpenCV import, so the config can check it cheaply).

The reacher-grabber is always in view at the bottom centre of the frame and moves
with the camera, so features on it would pull visual odometry towards zero
motion. ``DEFAULT_MASK`` (fractions of the frame: x from 0.25 to 0.75, y from 0.6
to the bottom edge) covers it in the synthetic world and in typical head- or
chest-mounted GoPro play videos; ``--mask x0,y0,x1,y1`` overrides it, ``--mask none``
turns it off.
"""

from __future__ import annotations

__all__ = ["DEFAULT_MASK", "parse_mask"]

DEFAULT_MASK = (0.25, 0.6, 0.75, 1.0)  # x0, y0, x1, y1 fractions: bottom centre (the grabber)


def parse_mask(text: str | tuple | list | None) -> tuple[float, float, float, float] | None:
    """``"x0,y0,x1,y1"`` fractions (or "none") -> a tuple, or None; ValueError naming ``--mask``."""
    if text is None:
        return None
    if isinstance(text, str):
        if text.strip().lower() in ("", "none", "off"):
            return None
        parts = text.split(",")
    else:
        parts = list(text)
    if not parts:
        return None
    try:
        vals = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(f"--mask {text!r} must be four fractions x0,y0,x1,y1 (e.g. 0.25,0.6,0.75,1) "
                         "or 'none'") from None
    if len(vals) != 4 or not all(0.0 <= v <= 1.0 for v in vals) or vals[0] >= vals[2] or vals[1] >= vals[3]:
        raise ValueError(f"--mask {text!r} must be four fractions 0 <= x0 < x1 <= 1, 0 <= y0 < y1 <= 1 "
                         "(x0,y0,x1,y1) or 'none'")
    return vals  # type: ignore[return-value]
