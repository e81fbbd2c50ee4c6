"""Feature tracks for the VO: KLT with a forward-backward check, corners replenished outside the mask.

Each tracked point keeps an integer id for as long as it is followed, so the
state machine (``odometry``) can match frames by id. Pixel constants are at a
240-pixel short side and scale with the tracking image.
"""

from __future__ import annotations

import cv2
import numpy as np

from playful.ingest.vo.solvers import bearing

__all__ = ["Tracker"]

FB_MAX_PX = 1.0   # forward-backward KLT error, pixels at tracking size
REPLENISH = 0.5   # detect new corners when fewer than this fraction of max_features survive


class Tracker:
    """Feed grayscale frames with :meth:`track`; each call gives the (ids, pixel positions) followed into it."""

    def __init__(self, camera, mask: tuple[float, float, float, float] | None, max_features: int):
        self.cam = camera
        self.max_features = max_features
        s = min(camera.width, camera.height) / 240.0
        self.min_dist = max(5, int(round(8 * s)))
        self.mask_img = self._mask_image(mask)
        self.prev_gray: np.ndarray | None = None
        self.pts = np.zeros((0, 2), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.vel = np.zeros((0, 2))
        self.next_id = 0

    def _mask_image(self, mask) -> np.ndarray:
        m = np.full((self.cam.height, self.cam.width), 255, np.uint8)
        if mask is not None:
            x0, y0, x1, y1 = mask
            m[int(y0 * self.cam.height):int(np.ceil(y1 * self.cam.height)),
              int(x0 * self.cam.width):int(np.ceil(x1 * self.cam.width))] = 0
        return m

    def _in_mask(self, pts: np.ndarray) -> np.ndarray:
        x = np.clip(pts[:, 0].round().astype(int), 0, self.cam.width - 1)
        y = np.clip(pts[:, 1].round().astype(int), 0, self.cam.height - 1)
        inside = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] <= self.cam.width - 1) & \
            (pts[:, 1] <= self.cam.height - 1)
        return inside & (self.mask_img[y, x] > 0)

    def _predict(self, R21: np.ndarray | None) -> np.ndarray:
        """Where the points should be: the IMU rotation if known, else each track's last velocity."""
        if R21 is not None:
            y = bearing(self.cam.normalise(self.pts)) @ R21.T
            ok = y[:, 2] > 0.05
            pred = self.pts + self.vel
            if ok.any():
                pred[ok] = self.cam.project(y[ok, :2] / y[ok, 2:3])
            return pred.astype(np.float32)
        return (self.pts + self.vel).astype(np.float32)

    def track(self, gray: np.ndarray, R21: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Follow the points into ``gray`` (``R21``: the rotation since the last frame, if known)."""
        if self.prev_gray is not None and len(self.pts):
            p0 = self.pts.reshape(-1, 1, 2)
            guess = self._predict(R21).reshape(-1, 1, 2)
            lk = dict(winSize=(15, 15), maxLevel=3, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                      criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
            p1, st, _ = cv2.calcOpticalFlowPyrLK(self.prev_gray, gray, p0, guess.copy(), **lk)
            p0r, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self.prev_gray, p1, p0.copy(), **lk)
            fb = np.linalg.norm((p0r - p0).reshape(-1, 2), axis=1)
            p1 = p1.reshape(-1, 2)
            ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < FB_MAX_PX) & self._in_mask(p1)
            vel = p1 - self.pts
            self.pts, self.ids, self.vel = p1[ok].astype(np.float32), self.ids[ok], vel[ok]
        else:
            self.pts, self.ids = np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
            self.vel = np.zeros((0, 2))
        if len(self.pts) < REPLENISH * self.max_features:
            mask = self.mask_img.copy()
            for x, y in self.pts:
                cv2.circle(mask, (int(x), int(y)), self.min_dist, 0, -1)
            new = cv2.goodFeaturesToTrack(gray, self.max_features - len(self.pts), 0.005, self.min_dist,
                                          mask=mask, blockSize=5)
            if new is not None:
                new = new.reshape(-1, 2).astype(np.float32)
                self.pts = np.concatenate([self.pts, new])
                v0 = np.median(self.vel, axis=0) if len(self.vel) else np.zeros(2)
                self.vel = np.concatenate([self.vel, np.tile(v0, (len(new), 1))])
                self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + len(new))])
                self.next_id += len(new)
        self.prev_gray = gray
        return self.ids.copy(), self.pts.copy()
