"""The current map: landmarks by track id, each track's anchor, the last keyframe.

At a keyframe every track is (re-)triangulated from its first keyframe observation, its
anchor: the longest baseline, so depth, and with it scale, improves the longer a point is
seen, and a landmark keeps the widest angle it was triangulated at. New landmarks are placed
with poses that came from older ones, so relative scale carries along the recording.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from playful.ingest.vo.frames import Anchor, Frame
from playful.ingest.vo.solvers import bearing, project, triangulate

__all__ = ["LocalMap"]


def _ignore(track: int, X: np.ndarray) -> None:
    pass


class LocalMap:
    """One map's landmarks; :meth:`reset` starts the next (the dicts are replaced, never cleared:
    a lost map's landmarks may still fix the next one's scale)."""

    def __init__(self, ransac: float, min_angle_deg: float,
                 on_landmark: Callable[[int, np.ndarray], None] = _ignore):
        self.ransac, self.min_angle_deg = ransac, min_angle_deg  # reprojection threshold (normalised), degrees
        self.on_landmark = on_landmark  # told of every landmark placed or moved
        self.reset()

    def reset(self) -> None:
        self.landmarks: dict[int, np.ndarray] = {}  # track id -> (3,) world point
        self.anchors: dict[int, Anchor] = {}
        self.keyframe: Frame | None = None
        self.visible = 0  # landmarks the keyframe sees

    def landmark(self, track: int, X: np.ndarray) -> None:
        self.landmarks[track] = X
        self.on_landmark(track, X)

    def drop(self, track: int) -> None:
        """An outlier leaves the map (a drifting track, a moving object); a later anchor may bring it back."""
        self.landmarks.pop(track, None)
        self.anchors.pop(track, None)

    def begin(self, first: Frame, second: Frame, ids: np.ndarray, X: np.ndarray, angle: np.ndarray,
              good: np.ndarray, shared: np.ndarray) -> None:
        """A new map's landmarks ``X[good]`` of tracks ``ids`` (triangulated at ``angle`` degrees from the
        two views), every track ``first`` shares with ``second`` (positions ``shared`` in ``first``)
        anchored at ``first``; ``second`` is the keyframe."""
        for j in np.flatnonzero(good):
            self.landmark(int(ids[j]), X[j])
        for i in shared:
            self.anchors[int(first.ids[i])] = Anchor(first.xn[i], first.R, first.C, 0.0)
        for j in np.flatnonzero(good):
            self.anchors[int(ids[j])].angle = float(angle[j])
        self.keyframe, self.visible = second, int(good.sum())
        self.anchor_new(second)

    def anchor_new(self, fr: Frame) -> None:
        """Anchor the tracks that have none at ``fr``."""
        for j, i in enumerate(fr.ids):
            if int(i) not in self.anchors:
                self.anchors[int(i)] = Anchor(fr.xn[j], fr.R, fr.C, 0.0)

    def add_keyframe(self, fr: Frame) -> None:
        """Triangulate every track of ``fr`` from its anchor; keep the widest angle."""
        live = set(int(i) for i in fr.ids)
        for gone in [i for i in self.anchors if i not in live]:
            del self.anchors[gone]
            self.landmarks.pop(gone, None)
        js = [j for j, i in enumerate(fr.ids) if int(i) in self.anchors]
        if js:
            self._triangulate(fr, np.array(js))
        self.anchor_new(fr)
        self.keyframe = fr
        self.visible = sum(1 for i in fr.ids if int(i) in self.landmarks)

    def _triangulate(self, fr: Frame, js: np.ndarray) -> None:
        anc = [self.anchors[int(fr.ids[j])] for j in js]
        C1 = np.array([a.C for a in anc])
        d1 = np.einsum("nij,nj->ni", np.array([a.R for a in anc]), bearing(np.array([a.xn for a in anc])))
        d2 = bearing(fr.xn[js]) @ fr.R.T
        X, s, u, ang = triangulate(C1, d1, fr.C[None, :], d2)
        p2, z2 = project(fr.R, fr.C, X)
        err2 = np.linalg.norm(p2 - fr.xn[js], axis=1)
        ok = (s > 0) & (u > 0) & (ang >= self.min_angle_deg) & (err2 < self.ransac) & (z2 > 0)
        for n, j in enumerate(js):
            a = anc[n]
            if ok[n] and ang[n] > a.angle:
                self.landmark(int(fr.ids[j]), X[n])
                a.angle = float(ang[n])

    def shift(self, offset: np.ndarray) -> None:
        """Move every landmark and anchor by ``offset`` (new arrays: the anchors' old centres are frames' too)."""
        for t in list(self.landmarks):
            self.landmark(t, self.landmarks[t] + offset)
        for a in self.anchors.values():
            a.C = a.C + offset
