"""One photo's camera from 3-D points on the head and the 2-D points clicked on the photo (paper §3.2: the photos'
viewing parameters recovered from corresponding points).

The camera is OpenCV's pinhole: x_px = K [R | t] X, with K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] (square pixels), R
and t mapping the head frame (metres) to the camera frame (x right, y down, z forward, metres).

The fit, for n >= MIN_PAIRS pairs of points that do not lie in one plane:
1. focal length: from the 35 mm equivalent (EXIF) where known, otherwise each of FOCAL_CANDIDATES x the image's
   longer side is tried; for each, a RANSAC pose (cv2.solvePnPRansac) with the principal point at the image centre,
   and the focal length whose pose has the most pairs within the threshold (then the smallest median error) wins;
2. on those inliers, cv2.calibrateCamera refines focal length and pose from that guess; the principal point and the
   lens distortion stay fixed by default — a single view cannot tell them from the pose, and freeing them overfits
   (Hartley & Zisserman 2003, §7.3–7.4: the minimal camera for a few points is the one with the fewest unknowns);
3. every pair is measured again against the refined camera; pairs beyond the threshold are rejected (a mis-click) and
   the refinement repeated on the rest, until the inlier set stops changing.
Residuals are reported per pair in pixels (rejected ones too), with the RMS over the inliers.
"""

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError

MIN_PAIRS = 6
# Focal lengths tried when none is known, as multiples of the image's longer side (a 15 mm to 140 mm lens in 35 mm
# terms on a 3:2 frame), geometrically spaced.
FOCAL_CANDIDATES = tuple(float(x) for x in np.geomspace(0.5, 3.2, 4))
# The RANSAC and rejection threshold, px: this fraction of the image's longer side, at least RANSAC_MIN_PX.
RANSAC_FRACTION = 0.002
RANSAC_MIN_PX = 4.0
# RANSAC draws: with 3 mis-clicks among 20 pairs a draw of 5 is clean with probability 0.4, so 20 draws all fail with
# probability 4e-5 (and each draw costs: 60 made a fit ~3x slower).
RANSAC_ITERATIONS = 20
# Points whose spread across their thinnest direction is under this fraction of the widest are "in one plane": one
# view of a plane does not fix the focal length (a calibration needs depth in the scene).
PLANAR_RATIO = 0.05
# The diagonal of a 35 mm frame, mm, for 35 mm-equivalent focal lengths.
FULL_FRAME_DIAGONAL_MM = float(np.hypot(36.0, 24.0))


@dataclass(frozen=True)
class PhotoCamera:
    """A calibrated photo.

    name: the photo's name (for messages). image_size: (width, height) px. K: (3, 3) float64 intrinsics.
    rotation: (3, 3) float64 and translation: (3,) float64 m, head frame -> camera frame (OpenCV axes).
    residuals_px: (n,) float64, each pair's reprojection error against this camera. inliers: (n,) bool, the pairs
    the fit used (False: rejected as a mis-click). rms_px: RMS of the inliers' residuals. seconds: the fit's time.
    """

    name: str
    image_size: tuple[int, int]
    K: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    residuals_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    rms_px: float = 0.0
    seconds: float = 0.0

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    @property
    def centre(self) -> np.ndarray:
        """(3,) float64 m: the camera's optical centre in the head frame."""
        return -self.rotation.T @ self.translation

    def project(self, points: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions (k, 2) float64 of head-frame points (k, 3) m, and their depths (k,) m along the optical
        axis (not positive: behind the camera; their pixels are meaningless)."""
        p = np.asarray(points, np.float64).reshape(-1, 3) @ self.rotation.T + self.translation
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (p[:, :2] / z[:, None]) * [self.K[0, 0], self.K[1, 1]] + self.K[:2, 2]
        return uv, z


@dataclass
class PhotoPoints:
    """One photo's pairs: file (as named in the pairs file), focal_35mm (or None), labels (k,) (landmark names or
    "point N"), points_3d (k, 3) float64 m head frame, points_2d (k, 2) float64 px."""

    file: str
    focal_35mm: float | None
    labels: list[str]
    points_3d: np.ndarray
    points_2d: np.ndarray


def focal_from_35mm(focal_35mm: float, image_size: tuple[int, int]) -> float:
    """Focal length in px from a 35 mm-equivalent focal length (EXIF FocalLengthIn35mmFilm), matched on the
    diagonal as the EXIF standard does."""
    w, h = image_size
    return float(focal_35mm) * float(np.hypot(w, h)) / FULL_FRAME_DIAGONAL_MM


def calibrate_photo(points_3d: npt.ArrayLike, points_2d: npt.ArrayLike, image_size: tuple[int, int],
                    name: str = "photo", focal_px: float | None = None, threshold_px: float | None = None,
                    free_principal_point: bool = False, free_distortion: bool = False) -> PhotoCamera:
    """Fit one photo's camera (module docstring).

    points_3d: (n, 3) head-frame points, metres. points_2d: (n, 2) their pixels on the photo (x right, y down, origin
    at the top-left corner of the top-left pixel). image_size: (width, height) px. focal_px: a known or EXIF focal
    length (px; focal_from_35mm), used as the start (None: searched). threshold_px: RANSAC and rejection threshold
    (None: RANSAC_FRACTION of the longer side, at least RANSAC_MIN_PX).
    Returns a PhotoCamera. Raises MimeticError naming the photo (and the pair) for fewer than MIN_PAIRS pairs,
    non-finite or out-of-image points, points in one plane, or no consistent camera.
    """
    import cv2

    t0 = time.perf_counter()
    X = np.asarray(points_3d, np.float64)
    x = np.asarray(points_2d, np.float64)
    w, h = (int(image_size[0]), int(image_size[1]))
    _check(X, x, w, h, name)
    n = len(X)
    threshold = float(threshold_px) if threshold_px is not None else max(RANSAC_MIN_PX, RANSAC_FRACTION * max(w, h))
    centre = np.array([w / 2.0, h / 2.0])
    Xf = np.ascontiguousarray(X, np.float32).reshape(-1, 1, 3)
    xf = np.ascontiguousarray(x, np.float32).reshape(-1, 1, 2)
    zero = np.zeros(5)

    def K_of(f):
        return np.array([[f, 0.0, centre[0]], [0.0, f, centre[1]], [0.0, 0.0, 1.0]])

    def residuals(K, rvec, tvec, dist: Any = zero):
        proj, _ = cv2.projectPoints(X, rvec, tvec, K, dist)
        return np.linalg.norm(proj.reshape(-1, 2) - x, axis=1)

    # 1. The focal length: known, or the best RANSAC pose over the candidates.
    candidates = [float(focal_px)] if focal_px else [c * max(w, h) for c in FOCAL_CANDIDATES]
    best = None
    for f in candidates:
        K = K_of(f)
        ok, rvec, tvec, idx = cv2.solvePnPRansac(Xf, xf, K, zero, reprojectionError=threshold,
                                                 iterationsCount=RANSAC_ITERATIONS, confidence=0.999,
                                                 flags=cv2.SOLVEPNP_EPNP)
        if not ok or idx is None or len(idx) < MIN_PAIRS:
            continue
        r = residuals(K, rvec, tvec)
        score = (int((r < threshold).sum()), -float(np.median(r)))
        if best is None or score > best[0]:
            best = (score, f, rvec, tvec)
    if best is None:
        raise MimeticError(f"{name}: no camera fits the {n} point pairs (check that each 2-D point was clicked on "
                           f"the photo where its 3-D point is)")
    _, f, rvec, tvec = best
    inliers = residuals(K_of(f), rvec, tvec) < threshold

    # 2-3. Refine on the inliers; re-measure every pair; repeat while the inlier set changes.
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST)
    if not free_principal_point:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    if not free_distortion:
        flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
    else:
        flags |= cv2.CALIB_FIX_K3
    K, dist = K_of(f), zero.copy()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    for _ in range(5):
        if inliers.sum() < MIN_PAIRS:
            raise MimeticError(f"{name}: only {int(inliers.sum())} of {n} point pairs agree on one camera (at least "
                               f"{MIN_PAIRS} must); the others are off by more than {threshold:.1f} px")
        _, K, dist, rv, tv = cv2.calibrateCamera([Xf[inliers]], [xf[inliers]], (w, h), K.copy(), dist.copy(),
                                                 flags=flags, criteria=criteria)
        rvec, tvec = rv[0], tv[0]
        r = residuals(K, rvec, tvec, dist)
        now = r < threshold
        if np.array_equal(now, inliers):
            break
        inliers = now
    R = cv2.Rodrigues(rvec)[0]
    t = tvec.reshape(3)
    depth = X @ R.T + t
    if np.any(depth[:, 2] <= 0):
        bad = int(np.nonzero(depth[:, 2] <= 0)[0][0])
        raise MimeticError(f"{name}: pair {bad + 1}'s 3-D point lies behind the fitted camera: the pairs do not "
                           f"come from one photo of this head")
    if free_distortion and np.any(dist):
        # The returned camera is a pinhole: distortion, when freed, is reported in the residuals only.
        r = residuals(K, rvec, tvec, dist)
    return PhotoCamera(name=name, image_size=(w, h), K=np.asarray(K, np.float64), rotation=R, translation=t,
                       residuals_px=r, inliers=inliers.copy(), rms_px=float(np.sqrt(np.mean(r[inliers] ** 2))),
                       seconds=time.perf_counter() - t0)


def _check(X, x, w, h, name):
    if X.ndim != 2 or X.shape[1] != 3 or x.ndim != 2 or x.shape[1] != 2 or len(X) != len(x):
        raise MimeticError(f"{name}: the 3-D points must be (n, 3) and the 2-D points (n, 2), as many of each; got "
                           f"{X.shape} and {x.shape}")
    if not (w > 0 and h > 0):
        raise MimeticError(f"{name}: image size {w} x {h} px is not an image")
    if len(X) < MIN_PAIRS:
        raise MimeticError(f"{name}: {len(X)} point pairs; a camera needs at least {MIN_PAIRS}")
    for i in range(len(X)):
        if not (np.isfinite(X[i]).all() and np.isfinite(x[i]).all()):
            raise MimeticError(f"{name}: pair {i + 1} has a non-finite coordinate")
        if not (0 <= x[i, 0] <= w and 0 <= x[i, 1] <= h):
            raise MimeticError(f"{name}: pair {i + 1}'s 2-D point ({x[i, 0]:.1f}, {x[i, 1]:.1f}) px lies outside "
                               f"the {w} x {h} image")
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[2] < PLANAR_RATIO * s[0]:
        raise MimeticError(f"{name}: the {len(X)} 3-D points lie nearly in one plane (spread "
                           f"{s[2] / np.sqrt(len(X)) * 1000:.1f} mm across it, {s[0] / np.sqrt(len(X)) * 1000:.1f} mm "
                           f"along it); pick points at different depths (nose tip, eye corners, ears)")


def blender_camera(camera: PhotoCamera, sensor_mm: float = 36.0) -> dict[str, object]:
    """The Blender camera that sees what `camera` saw: lens (mm) and sensor width (mm) with sensor_fit 'AUTO' (the
    sensor spans the image's longer side), shift_x / shift_y (the principal point's offset from the image centre, in
    units of the longer side, as Blender counts them), resolution (width, height) px, and matrix_world (4, 4): the
    camera's pose in the head frame with Blender's camera axes (x right, y up, looking down -z)."""
    w, h = camera.image_size
    side = float(max(w, h))
    K = camera.K
    flip = np.diag([1.0, -1.0, -1.0])         # OpenCV's camera axes (y down, z forward) to Blender's
    M = np.eye(4)
    M[:3, :3] = camera.rotation.T @ flip
    M[:3, 3] = camera.centre
    return {"lens_mm": float(K[0, 0]) * sensor_mm / side, "sensor_mm": float(sensor_mm),
            "shift_x": (w / 2.0 - float(K[0, 2])) / side, "shift_y": (float(K[1, 2]) - h / 2.0) / side,
            "resolution": (int(w), int(h)), "matrix_world": M}


def camera_record(camera: PhotoCamera) -> dict[str, Any]:
    """A JSON-ready record of a camera (to store with the head and re-bake after a mesh edit without new clicks):
    name, image_size, K (3x3), rotation (3x3), translation (3,) m, residuals_px, inliers, rms_px."""
    return {"name": camera.name, "image_size": [int(camera.image_size[0]), int(camera.image_size[1])],
            "K": np.asarray(camera.K, float).tolist(), "rotation": np.asarray(camera.rotation, float).tolist(),
            "translation": np.asarray(camera.translation, float).tolist(),
            "residuals_px": np.asarray(camera.residuals_px, float).tolist(),
            "inliers": np.asarray(camera.inliers, bool).tolist(), "rms_px": float(camera.rms_px)}


def camera_from_record(record: dict[str, Any], where: str = "camera") -> PhotoCamera:
    """The PhotoCamera of a camera_record. Raises MimeticError naming `where` when the record is incomplete or not
    a camera (a rotation that is not one, a non-positive focal length)."""
    try:
        K = np.array(record["K"], np.float64).reshape(3, 3)
        R = np.array(record["rotation"], np.float64).reshape(3, 3)
        t = np.array(record["translation"], np.float64).reshape(3)
        w, h = (int(v) for v in record["image_size"])
        name = str(record["name"])
    except (KeyError, TypeError, ValueError) as e:
        raise MimeticError(f"{where}: not a stored photo camera ({e})") from None
    if not (np.isfinite(K).all() and np.isfinite(R).all() and np.isfinite(t).all()) or K[0, 0] <= 0 or w <= 0 \
            or h <= 0 or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise MimeticError(f"{where}: the stored camera of '{name}' is not a valid camera")
    return PhotoCamera(name, (w, h), K, R, t, np.array(record.get("residuals_px", []), np.float64),
                       np.array(record.get("inliers", []), bool), float(record.get("rms_px", 0.0)))
