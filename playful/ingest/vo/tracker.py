"""Feature tracks for the VO: KLT with a forward-backward check, corners replenished outside the mask.

Each tracked point keeps an integer id for as long as it is followed, so the
state machine (``lifecycle``) can match frames by id. The tracker also paces the
VO: :meth:`Tracker.wants` says whether a frame between two kept ones is worth
tracking. Two set-ups, with and without IMU rotations, are chosen by
:meth:`Tracker.for_vo`. Its figures are ``VOTuning``'s tracking ones.
"""

from __future__ import annotations

import cv2
import numpy as np

from playful.ingest.vo.options import VOTuning
from playful.ingest.vo.solvers import bearing

__all__ = ["Tracker", "edge_normals"]


class Tracker:
    """Feed grayscale frames with :meth:`track`; each call gives the (ids, pixel positions) followed into it.

    Frames between kept frames are worth tracking only when following points from
    one kept frame to the next is hard: :meth:`wants` says whether to feed the
    next one. ``dense`` (no IMU: KLT's prediction is then only each point's last
    velocity) feeds every offered frame.
    """

    def __init__(self, camera, mask: tuple[float, float, float, float] | None, max_features: int,
                 window: int = 15, dense: bool = True, fast: bool = False, redetect_frames: int = 1,
                 back_levels: int | None = None, edges: bool = False, tuning: VOTuning = VOTuning()):
        self.cam, self.tuning = camera, tuning
        # FAST corners cost a tenth of Shi-Tomasi's
        self.fast = cv2.FastFeatureDetector_create(tuning.fast_threshold, True) if fast else None
        self.max_features = max_features
        self.window, self.dense, self.redetect_frames = window, dense, redetect_frames
        self.back_levels = tuning.klt_levels if back_levels is None else back_levels  # the backward check's
        self.edges = edges
        s = min(camera.width, camera.height) / tuning.reference_short_side
        self.hard_px = tuning.hard_px * s
        self.min_dist = max(5, int(round(8 * s)))
        self.mask_img = self._mask_image(mask)
        self.prev_gray: np.ndarray | None = None
        self.pts = np.zeros((0, 2), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.vel = np.zeros((0, 2))
        self.normals = np.zeros((0, 2))  # ``edges``: each point's edge normal (pixels), zero off edges
        self.next_id = 0
        self._detected_to, self._since_detect = 0, redetect_frames
        self.hard = True         # the last kept-to-kept interval was hard to follow
        self._residual = 0.0     # KLT's correction of the predicted motion this interval, px (median, summed)
        self._kept_ids = np.zeros(0, np.int64)  # points at the last kept frame
        self.detections = 0      # times corners were searched for

    def wants(self, kept: bool) -> bool:
        """Whether to feed a frame (kept frames always; others when tracking is dense or was hard)."""
        return kept or self.dense or self.hard

    @classmethod
    def for_vo(cls, camera, mask, imu: bool, max_features: int | None = None,
               tuning: VOTuning = VOTuning()) -> "Tracker":
        """The tracker the VO uses.

        With IMU rotations predicting every point, KLT needs only a small window and a
        short backward check, FAST corners and 120 points do, detection can wait while
        no tracks are lost, and frames between kept ones are tracked only after a hard
        interval: on ``benchmarks/vo.py`` the same accuracy at under half the cost.
        Without IMU the prediction is each point's last velocity and vision also solves
        the rotation, which each of those savings made measurably worse: every offered
        frame, a wider window, Shi-Tomasi corners, 200 points. Without IMU it also gives
        each point's edge normal, for the refinement (``edge_normals``).
        """
        if imu:
            return cls(camera, mask, max_features or 120, window=11, dense=False, fast=True,
                       redetect_frames=tuning.redetect_frames, back_levels=1, tuning=tuning)
        return cls(camera, mask, max_features or 200, window=15, dense=True, fast=False, edges=True, tuning=tuning)

    def _mask_image(self, mask) -> np.ndarray:
        m = np.full((self.cam.height, self.cam.width), 255, np.uint8)
        if mask is not None:
            x0, y0, x1, y1 = mask
            m[int(y0 * self.cam.height):int(np.ceil(y1 * self.cam.height)),
              int(x0 * self.cam.width):int(np.ceil(x1 * self.cam.width))] = 0
        return m

    def _detect(self, gray: np.ndarray, mask: np.ndarray, n: int) -> np.ndarray:
        """Up to ``n`` new corners where ``mask`` allows, at least ``min_dist`` apart, strongest first."""
        self.detections += 1
        t = self.tuning
        if self.fast is not None:
            # FAST's threshold is absolute: follow the view's contrast, lower when it gives too few corners
            # (a dim, plain room), higher when it gives far more than needed (cheaper, stronger ones)
            for _ in range(3):
                new, found = self._detect_fast(gray, mask, n)
                enough = len(self.pts) + len(new) >= t.replenish * self.max_features
                th = self.fast.getThreshold()
                if enough and found > 4 * n and th < t.fast_max:
                    self.fast.setThreshold(th + 1)
                if enough:
                    return new
                if th <= t.fast_min:
                    break
                self.fast.setThreshold(max(t.fast_min, th // 2))
            # a low-contrast view: Shi-Tomasi's threshold is relative to the strongest corner
        new = cv2.goodFeaturesToTrack(gray, n, 0.005, self.min_dist, mask=mask, blockSize=5)
        return np.zeros((0, 2), np.float32) if new is None else new.reshape(-1, 2).astype(np.float32)

    def _detect_fast(self, gray: np.ndarray, mask: np.ndarray, n: int) -> tuple[np.ndarray, int]:
        kps = sorted(self.fast.detect(gray, mask), key=lambda k: -k.response)
        # greedy spacing, strongest first, on a grid of min_dist cells: a taken corner blocks its cell
        # and the eight around it (a flat bytearray: this loop sees every corner FAST found)
        cell = self.min_dist
        cols = self.cam.width // cell + 3
        blocked = bytearray(cols * (self.cam.height // cell + 3))
        out = []
        for k in kps:
            x, y = k.pt
            i = (int(y // cell) + 1) * cols + int(x // cell) + 1
            if blocked[i]:
                continue
            for j in (i - cols - 1, i - 1, i + cols - 1):
                blocked[j] = blocked[j + 1] = blocked[j + 2] = 1
            out.append(k.pt)
            if len(out) >= n:
                break
        return np.array(out, np.float32).reshape(-1, 2), len(kps)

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

    def track(self, gray: np.ndarray, R21: np.ndarray | None = None,
              kept: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Follow the points into ``gray`` (``R21``: the rotation since the last frame, if known);
        with ``edges``, :attr:`normals` then holds their edge normals."""
        if self.prev_gray is not None and len(self.pts):
            self._follow(gray, R21)
        else:
            self.pts, self.ids = np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
            self.vel = np.zeros((0, 2))
        self._since_detect += 1
        # a plain view may hold fewer corners than wanted: then detecting again every frame finds the
        # same few; wait until tracks were lost or a few frames passed
        if len(self.pts) < self.tuning.replenish * self.max_features and (
                len(self.pts) < 0.9 * self._detected_to or self._since_detect >= self.redetect_frames):
            self._replenish(gray)
        self.prev_gray = gray
        if self.edges:
            self.normals = edge_normals(gray, self.pts, ratio=self.tuning.edge_ratio)
        if kept:
            survived = np.isin(self._kept_ids, self.ids, assume_unique=True).mean() if len(self._kept_ids) else 0.0
            self.hard = self._residual > self.hard_px or survived < self.tuning.hard_survival
            self._residual, self._kept_ids = 0.0, self.ids.copy()
        return self.ids.copy(), self.pts.copy()

    def _follow(self, gray: np.ndarray, R21: np.ndarray | None) -> None:
        """KLT from the last frame, started at the prediction, with a backward check; points that fail
        it or move into the mask end."""
        p0 = self.pts.reshape(-1, 1, 2)
        guess = self._predict(R21).reshape(-1, 1, 2)
        lk = dict(winSize=(self.window, self.window), maxLevel=self.tuning.klt_levels,
                  flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self.prev_gray, gray, p0, guess.copy(), **lk)
        # the check starts at the answer it expects, so it needs no coarse pyramid levels
        back = lk | {"maxLevel": self.back_levels}
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self.prev_gray, p1, p0.copy(), **back)
        fb = np.linalg.norm((p0r - p0).reshape(-1, 2), axis=1)
        st = st.ravel() & st2.ravel() & (fb < self.tuning.fb_max_px)
        p1 = p1.reshape(-1, 2)
        ok = (st.ravel() == 1) & self._in_mask(p1)
        vel = p1 - self.pts
        if ok.any():
            self._residual += float(np.median(np.linalg.norm(p1[ok] - guess.reshape(-1, 2)[ok], axis=1)))
        self.pts, self.ids, self.vel = p1[ok].astype(np.float32), self.ids[ok], vel[ok]

    def _replenish(self, gray: np.ndarray) -> None:
        """New corners away from the tracked ones, with new ids and the median velocity."""
        self._since_detect = 0
        mask = self.mask_img.copy()
        for x, y in self.pts:
            cv2.circle(mask, (int(x), int(y)), self.min_dist, 0, -1)
        new = self._detect(gray, mask, self.max_features - len(self.pts))
        if len(new):
            self.pts = np.concatenate([self.pts, new])
            v0 = np.median(self.vel, axis=0) if len(self.vel) else np.zeros(2)
            self.vel = np.concatenate([self.vel, np.tile(v0, (len(new), 1))])
            self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + len(new))])
            self.next_id += len(new)
        self._detected_to = len(self.pts)


def edge_normals(gray: np.ndarray, pts: np.ndarray, block: int = 5,
                 ratio: float = VOTuning.edge_ratio) -> np.ndarray:
    """(n, 2) unit normal of the edge each point lies on, in pixels, where the structure tensor of
    its ``block`` window has an eigenvalue ratio under ``ratio``; zero elsewhere.

    KLT follows such a point across its edge only: along it the image does not change, so the
    point slides (the aperture problem) and only its distance across the edge is measured.
    """
    out = np.zeros((len(pts), 2))
    if not len(pts):
        return out
    h = block // 2
    x = np.clip(np.rint(pts[:, 0]).astype(int), h + 1, gray.shape[1] - 2 - h)
    y = np.clip(np.rint(pts[:, 1]).astype(int), h + 1, gray.shape[0] - 2 - h)
    o = np.arange(-h - 1, h + 2)
    patch = gray[y[:, None, None] + o[None, :, None], x[:, None, None] + o[None, None, :]].astype(np.float32)
    dx, dy = patch[:, :, 2:] - patch[:, :, :-2], patch[:, 2:] - patch[:, :-2]
    gx = 3 * (dx[:, :-2] + dx[:, 2:]) + 10 * dx[:, 1:-1]  # Scharr: central differences alone are
    gy = 3 * (dy[:, :, :-2] + dy[:, :, 2:]) + 10 * dy[:, :, 1:-1]  # off by up to 4-5 deg at 25 deg
    a, b, c = (gx * gx).sum((1, 2)), (gy * gy).sum((1, 2)), (gx * gy).sum((1, 2))
    half = (a + b) / 2
    disc = np.sqrt(np.maximum(half * half - (a * b - c * c), 0))
    edge = ((half - disc) < ratio * (half + disc)) & (half + disc > 1e-6)
    theta = 0.5 * np.arctan2(2 * c, a - b)  # direction of the larger eigenvector: across the edge
    out[edge, 0], out[edge, 1] = np.cos(theta[edge]), np.sin(theta[edge])
    return out
