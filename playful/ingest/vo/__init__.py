"""Monocular visual odometry on decoded frames (OpenCV, and numba without IMU), optionally aided by the GoPro IMU.

Pipeline, per tracked frame (grayscale, at ``VOOptions.track_size`` on the short side).
Every kept frame is tracked; the frames between kept ones (up to ``--vo-fps``: 15 a
second with IMU, 10 without) only where following points from one kept frame to the
next was hard (KLT moved them far from their predicted positions, or many were lost),
and always without IMU (``Tracker.wants``):

1. **Tracking** (``tracker``): KLT (``cv2.calcOpticalFlowPyrLK``) with a forward-backward check
   (``fb_max_px``); new corners when fewer than ``replenish`` x ``max_features``
   survive. With IMU: FAST corners (threshold following the view's contrast,
   Shi-Tomasi when a plain view gives too few), an 11 px window, 120 points;
   without: Shi-Tomasi corners (``cv2.goodFeaturesToTrack``), a 15 px window,
   200 points (``Tracker.for_vo``). Nothing is detected or kept inside the
   grabber mask (fractions ``x0, y0, x1, y1`` of the frame, ``DEFAULT_MASK``: the
   bottom-centre region where the reacher-grabber is always in view; it moves with
   the camera, so its features would pull the estimate towards zero motion).
   Points are undistorted to normalised coordinates (``Camera.normalise``:
   ``cv2.fisheye.undistortPoints`` or ``cv2.undistortPoints``).
2. **Rotation**: with IMU each frame's camera-to-world rotation comes from the
   gpmd track (``playful.ingest.imu_rotation``; ``camera_axes`` conventions): CORI,
   or for stabilised video (IORI present) the image's orientation CORI ⊗ IORI
   (``image_orientation``), else integrated GYRO; relative to the first
   tracked frame. Vision then solves only for positions, and the IMU rotation also
   predicts where each feature moves (KLT's initial flow), which keeps tracks
   through fast turns. Without IMU, rotation comes from the essential matrix
   (``cv2.findEssentialMat`` + ``cv2.recoverPose``) at initialisation and from PnP
   afterwards, replaced by the rotation of an essential matrix to the last
   keyframe (``cv2.USAC_ACCURATE``, all common tracks) where the two agree within
   ``e_agree_deg``: PnP rotations couple with landmark depth errors.
3. **Initialisation** (and re-initialisation): wait until the rotation-compensated
   median parallax to the first frame exceeds ``init_px`` (``init_px_no_imu``, which
   eases off after ``init_ease_s`` of waiting to ``init_ease_to`` of it at the timeout:
   slow motion over a far scene), then solve the translation direction: with a known rotation R each
   correspondence gives ``t . (R x1 x x2) = 0``, a 2-point RANSAC + linear least
   squares problem (sign by cheirality); without IMU the essential matrix.
   Inliers are triangulated into landmarks; the frames in between get PnP poses
   on the new map, and so do the frames just before the first view that a rotation
   left at its centre (``relocalise_frames`` at most; the camera may have started to
   move while an earlier first view's tracks died out) where they see the new map,
   which is then shifted so that the earliest of them keeps its centre. Frames
   whose motion a pure rotation explains (the IMU's, or without IMU the nearest
   rotation to a homography) keep the first frame's centre: a camera that only
   turns makes zero steps, not noise. Without IMU, a frame whose motion that
   rotation explains to within ``init_px_no_imu`` never starts a map: the
   essential matrix is then near-degenerate, and a map built on its noise would
   misdirect the actions that follow.
4. **Tracking against the map**: every later frame's camera centre by RANSAC PnP
   on the visible landmarks (with known rotation: a linear 2-point problem,
   reweighted to reprojection error; otherwise ``cv2.solvePnPRansac`` + LM, which
   keeps the map down to ``min_landmarks_no_imu`` inliers: without IMU a lost map
   is a failure, and the refinement (7.) repairs the weaker poses).
   Outliers leave the map (a drifting track, a moving object) and may be
   triangulated again. Keyframes when the compensated parallax to the last
   keyframe exceeds ``keyframe_px`` or too few landmarks remain; at a keyframe
   every track is (re-)triangulated from its first keyframe observation (the
   longest baseline, so depth, and with it scale, improves as a point is seen
   longer: the local refinement). New landmarks are placed with poses that came
   from older ones, so relative scale carries along the recording. Without IMU,
   every ``local_ba_every`` frames the map's latest ``local_ba_frames`` valid frames
   and their landmarks are bundle-adjusted (as in 7.), and tracking goes on from
   the result: in a blank room the per-frame solvers drift into turning while the
   camera walks sideways, and PnP on landmarks triangulated from those poses
   drifts on, further than the windows of 7. can bring back.
5. **Pauses**: a frame whose rotation-compensated median flow to the previous
   frame is below ``pause_px`` keeps the previous centre (a zero step).
6. **Losing the map** (too few landmarks in view after a fast turn) with IMU
   rotations: a new map starts in the same segment, its first view the last posed
   frame (the frame that lost the map waits like any other, so the step into it
   is not forced to zero), its scale taken from landmarks of the old map seen
   again (median depth ratio), else from the old map's median landmark distance
   combined with the recent speed over the time the camera moved since the first
   view (the waiting frames' parallax to it, extrapolated back to zero, tells a
   still stretch from motion).
   **Failures** (too few tracks or inliers: blur, a white wall; without IMU, a
   lost map): the frame gets ``valid = False``, VO re-initialises in a new
   segment, and frames of different segments never form a valid action
   (:meth:`VOTrack.at`). Without IMU the new segment's first map still takes its
   scale from the old one as a replaced map does (actions are normalised per
   recording, so segments should agree in scale). An initialisation whose first
   view's tracks are gone starts again from a waiting frame a rotation placed that
   still shares tracks with the current one: without IMU the latest (a fresh first
   view would carry the last rotation into the turn), with IMU the earliest, so that
   the frames after it, which the rotation gave zero steps while the camera may
   have started to move, get poses on the new map. Waiting frames whose PnP on the
   new map fails keep the pose a rotation gave them, if any; with IMU, where their
   compensated parallax to the first view exceeds ``still_px``, moved along the
   baseline to the second view in proportion to that parallax. An initialisation that
   cannot succeed for ``init_timeout_s`` restarts from its latest waiting frame a
   rotation placed (a fresh first view at the next frame would be a zero step into
   it); its other waiting frames stay invalid unless a rotation explained their
   motion, and so do the waiting frames of an initialisation a failure ends.
   Nothing here raises for bad video.
7. **Refinement** (no IMU; ``refine``, ``bundle``): every segment's poses and landmarks
   (those seen at least ``ba_min_views`` times) are refined together by bundle
   adjustment (robust reprojection error, Levenberg-Marquardt with the points
   eliminated), in overlapping windows of ``ba_window`` poses, each holding the first
   ``ba_overlap`` where the window before left them (pose and scale carry on; the
   cost stays linear in the recording's length). A window is taken as soon as
   tracking can no longer change its frames (``frames.frozen_before``) and adjusted
   on a thread of its own while tracking goes on; frames behind that let their
   tracks go (with IMU, as soon as they freeze): memory grows by the poses alone,
   under 1 kB a tracked frame. Vision-only
   rotations are the weak part of the per-frame solvers (a 0.1 deg error turns a
   2 cm step at 1 m into a 5 deg direction error); the joint solution shares every
   frame's evidence. A point on an edge (its structure tensor's eigenvalues differ by
   more than ``edge_ratio``: in a plain room most Shi-Tomasi points lie on
   the edges of walls and furniture) is followed by KLT across its edge only; along
   it the point slides (the aperture problem). The tracker measures each point's edge
   normal in every frame (``tracker.edge_normals``), and the adjustment counts an edge
   observation's error along the edge by ``ba_edge_along`` only. With IMU rotations
   the per-frame solution already meets the accuracy targets, so the refinement is
   skipped there (it would cost time only).

Monocular scale is unknown: VO positions are in arbitrary units (the first
baseline), so actions are normalised per recording (``run-max``, a robust
maximum). ``quality`` is the PnP (or two-view) inlier ratio of each frame, times ``lens.WRONG_QUALITY``
where the lens check (``lens``: epipolar errors of sampled frame pairs read through the given and the
other camera model, with IMU rotations where there are; the refinement's reprojection errors) finds the
camera model wrong; the ingest summary then carries a warning naming the recording, the figures and ``--calib``.

Every tuned figure named above is a field of ``VOTuning`` (``options``), which ``VOOptions.tuning``
carries to every part.

Modules: ``odometry`` (``make_odometry``: which strategy for which input), ``imu_aided`` and
``visual_only`` (the two strategies), ``lifecycle`` (the life cycle they share: the state machine,
failures, frozen frames), ``initialise`` (a map from two views), ``map`` (landmarks and keyframes),
``scale`` (a new map's scale), ``vision`` (two-view solutions and rotations from the images),
``frames`` (the records and the state), ``track`` (the output), ``options`` (options and tuning),
``tracker`` (KLT feature tracks), ``solvers`` (triangulation, RANSAC solvers), ``refine`` (the
windowed refinement and tracking's local adjustment), ``bundle`` (bundle adjustment), ``kernels``
(inner loops of those two compiled by numba, where ``compiled`` finds it can be used), ``mask``
(the ``--mask`` option), ``lens`` (does the camera model fit), ``metrics``
(accuracy against ground truth, for benchmarks and tests). The package depends only on itself and
``playful.geometry``; the ingest side owns the adapters: ``playful.ingest.imu_rotation`` (rotations
from the gpmd track) and ``playful.ingest.vo_feeder`` (frames from the decoder, tracked and posed on
two threads). Accuracy and cost: ``benchmarks/vo.py``;
that a change leaves the poses alone: ``benchmarks/vo_replay.py``.
"""

from __future__ import annotations

from playful.ingest.vo.mask import DEFAULT_MASK, parse_mask

__all__ = ["DEFAULT_MASK", "ImuAidedOdometry", "VOOptions", "VOTrack", "VOTuning", "VisualOnlyOdometry",
           "make_odometry", "parse_mask"]

_LAZY = {"VOOptions": "options", "VOTuning": "options", "VOTrack": "track", "make_odometry": "odometry",
         "ImuAidedOdometry": "imu_aided", "VisualOnlyOdometry": "visual_only"}


def __getattr__(name: str):
    # Lazy, so that the ingest config can read the mask option without importing OpenCV.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"playful.ingest.vo.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'playful.ingest.vo' has no attribute {name!r}")
