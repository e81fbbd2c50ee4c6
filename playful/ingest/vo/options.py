"""What a VO run is given: the caller's options (:class:`VOOptions`) and the method's tuning (:class:`VOTuning`,
and :class:`Thresholds`, its pixel figures for one camera).

The options are what a user picks (mask, tracking size, point count, IMU or not, the
RANSAC draw); the tuning is what the method was tuned to, in one place, so that a test
or a benchmark can change one figure by passing another ``VOTuning`` instead of
patching a module. No OpenCV import here: the ingest config reads these cheaply.

Units: pixel figures marked "at the reference short side" hold for a tracking image of
``reference_short_side`` pixels and scale with it (noise-like figures: KLT's error,
RANSAC's threshold); those marked "at the reference focal length" hold for a focal
length of ``reference_focal`` pixels and scale with the focal length, so that they stand
for the same angle on a wide fisheye (parallax figures).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from playful.ingest.vo.mask import DEFAULT_MASK

__all__ = ["Thresholds", "VOOptions", "VOTuning"]


@dataclass(frozen=True)
class VOTuning:
    """Every tuned figure of the VO, with the values it was tuned to (see ``playful.ingest.vo``)."""

    # units
    reference_short_side: float = 240.0  # px: noise-like pixel figures hold at this tracking short side
    reference_focal: float = 160.0  # px: parallax figures hold at this focal length (90 deg over 320 px)

    # tracking (``tracker``)
    fb_max_px: float = 1.0       # forward-backward KLT error, px of the tracking image
    replenish: float = 0.5       # detect new corners when fewer than this share of the points survive
    klt_levels: int = 3          # KLT's pyramid levels above the image
    fast_threshold: int = 10     # FAST's starting intensity threshold (grey levels), adapting within ...
    fast_min: int = 2            # ... this lowest (a dim, plain view) ...
    fast_max: int = 40           # ... and this highest (far more corners than needed)
    redetect_frames: int = 4     # with IMU: frames between detections while no tracks are lost
    hard_px: float = 6.0         # KLT moved points this far (px at the reference short side) from their
                                 # prediction: track the frames in between ...
    hard_survival: float = 0.6   # ... or fewer of the last kept frame's points survived
    edge_ratio: float = 0.1      # a point whose structure tensor's smaller eigenvalue is under this share
                                 # of the larger lies on an edge (in a plain room most Shi-Tomasi points do)

    # poses against the map
    min_tracks: int = 15         # fewer tracked points: a failure
    min_inliers: int = 12        # fewer PnP or two-view inliers: a failure
    min_inlier_ratio: float = 0.3  # ... or under this share of the landmarks in view
    min_landmarks_no_imu: int = 8  # PnP inliers that keep the map without IMU: a lost map is a failure there,
                                   # and the bundle adjustments repair the weaker poses
    ransac_px: float = 1.5       # inlier threshold, px at the reference short side
    ransac_iterations: int = 64  # hypotheses of the VO's own 2-point RANSAC solvers
    e_min_points: int = 30       # common tracks for the essential matrix's rotation (no IMU) ...
    e_agree_deg: float = 3.0     # ... and its largest disagreement with PnP's
    keyframe_px: float = 5.0     # compensated parallax to the last keyframe that makes a new one (px at the
                                 # reference focal length, as all parallax figures)
    pause_px: float = 0.15       # compensated median flow under this: the camera did not move
    min_angle_deg: float = 1.0   # triangulation angle of a landmark

    # starting a map
    init_px: float = 6.0         # compensated parallax that starts a map, with IMU rotations
    init_px_no_imu: float = 10.0  # the same for the essential matrix, which needs a wider baseline
    still_px: float = 3.0        # no map: motion a rotation explains this well is a zero step
    homography_iterations: int = 200  # RANSAC draws of the no-IMU rotation test: enough (99.5 %) to find a
                                      # homography explaining 40 % of the points (below half, the median
                                      # parallax is an outlier's anyway)
    init_timeout_s: float = 3.0  # an initialisation that has not succeeded by then gives up its waiting frames
    init_ease_s: float = 2.0     # rotations from the images: after waiting this long, the parallax a map needs ...
    init_ease_to: float = 0.6    # ... eases off to this share at the timeout (slow motion over a far scene)
    min_shared: int = 5          # landmarks of a lost map seen again that fix a new map's scale
    relocalise_frames: int = 30  # at most this many frames before a new map's first view are posed on it

    # tracking's local bundle adjustment (no IMU)
    local_ba_every: int = 5      # every this many localised frames, adjust the map's latest valid ...
    local_ba_frames: int = 20    # ... frames (at most this many) ...
    local_ba_held: int = 5       # ... of which the oldest stay, and track on from the result

    # the refinement (no IMU; ``refine``)
    ba_min_views: int = 3        # observations of a landmark that enter a bundle adjustment
    ba_window: int = 60          # poses per window (a segment is refined in overlapping windows) ...
    ba_overlap: int = 15         # ... of which the first are held where the window before left them
    ba_huber_px: float = 0.5     # px where the loss turns linear: about twice the KLT noise
    ba_edge_along: float = 0.1   # an observation on an edge counts along it by this share (it slides there)
    ba_gate_px: float = 1.5      # observations further off than this after a first pass leave for a second

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0):
                raise ValueError(f"VOTuning.{f.name} must be a number >= 0, got {value!r}")
        if not self.ba_overlap < self.ba_window:
            raise ValueError(f"VOTuning.ba_overlap ({self.ba_overlap}) must be under ba_window ({self.ba_window})")
        if not self.local_ba_held < self.local_ba_frames:
            raise ValueError(f"VOTuning.local_ba_held ({self.local_ba_held}) must be under local_ba_frames "
                             f"({self.local_ba_frames})")
        if not self.init_ease_s < self.init_timeout_s:
            raise ValueError(f"VOTuning.init_ease_s ({self.init_ease_s}) must be under init_timeout_s "
                             f"({self.init_timeout_s})")
        if not 0 < self.init_ease_to <= 1:
            raise ValueError(f"VOTuning.init_ease_to must be in (0, 1], got {self.init_ease_to}")


@dataclass(frozen=True)
class VOOptions:
    """What the caller picks for one VO run."""

    mask: tuple[float, float, float, float] | None = DEFAULT_MASK  # grabber mask, fractions x0, y0, x1, y1
    track_size: int = 240     # short side of the tracking image, pixels
    max_features: int | None = None  # tracked points; None: 120 with IMU rotations, 200 without
    use_imu: bool = True      # rotations from the IMU where the caller gives a source of them
    seed: int = 0             # RANSAC draws: the VO's own solvers' generators, and the order OpenCV's RANSAC
                              # and USAC see the points in (their own draws ignore any seed): another seed
                              # gives another, equally likely estimate; benchmarks/vo_noise.py judges a
                              # change against that spread
    tuning: VOTuning = field(default_factory=VOTuning)


@dataclass(frozen=True)
class Thresholds:
    """The tuning's pixel figures for one camera, in the units they are compared in."""

    f: float             # focal length, px
    ransac: float        # inlier threshold, normalised units
    init_px: float       # compensated parallax that starts a map, px at this focal length
    keyframe_px: float
    pause_px: float
    still_px: float
    min_landmarks: int   # PnP inliers that keep the map

    @classmethod
    def for_camera(cls, camera, tuning: VOTuning, init_px: float, min_landmarks: int) -> Thresholds:
        """Noise-like figures scale with the tracking image, parallax ones (angles) with the focal length."""
        s = min(camera.width, camera.height) / tuning.reference_short_side
        f = camera.focal
        g = f / tuning.reference_focal
        return cls(f, tuning.ransac_px * s * (1.0 / f), init_px * g, tuning.keyframe_px * g, tuning.pause_px * g,
                   tuning.still_px * g, min_landmarks)
