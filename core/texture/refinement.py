"""Cameras refined by photo-consistency: after the clicks fix each photo's camera to about half a pixel, the photos'
own content aligns them to each other (issue 13's target is a bake within 0.7 dB of one through the true cameras).

Where two photos see the same surface they must show the same colour (after the levelling gains). Gauss-Newton steps
move all the cameras at once - each one's rotation, translation and focal length - to make every pair of photos agree
at the surface samples both see (a residual's Jacobian is each photo's image gradient times its projection's
Jacobian, cv2.projectPoints: a photometric bundle adjustment), while the clicked pairs stay a prior at their click
accuracy, which fixes where the whole set sits (agreement alone does not). Levenberg-Marquardt damping, a Huber weight
on the colour residuals (a highlight, an occlusion the mesh does not model) and a coarse-to-fine schedule (photos
blurred, then sharp) widen the basin. This is the alignment of Zhou & Koltun 2014 ("Color map optimization for 3D
reconstruction with consumer depth cameras", §4), with the focal length free and the clicks instead of a depth sensor
as the anchor. (Refining one photo at a time against the others' consensus drifts: measured 0.5-2.8 dB from the
true-camera bake where the joint step stays within 0.3.)

A refinement that leaves a photo's clicks off by more than MAX_CLICK_RMS_PX (RMS) is undone for that photo (the report
says so): the clicked camera stays. How far it moved the projection is reported, not limited: a frontal photo's clicks
(the face's landmarks, shallow in depth) leave its focal length and distance uncertain, and the refinement moves its
periphery by tens of pixels - toward the truth (measured on the generic head: 2.7 px mean lookup error to 0.1).
"""

import time
from typing import Any

import numpy as np

from ..geometry.mesh import face_normals
from ..geometry.surface_error import sample_surface
from .atlas import level_gains, photo_view, sample_photo, score_unit
from .calibration import PhotoCamera, PhotoPoints

# Surface samples the consistency is measured on; blur of the coarse and the fine level (photo px, Gaussian sigma);
# Gauss-Newton steps per level (on all the cameras at once).
SAMPLES = 40_000
LEVELS_PX = (2.0, 0.7)
STEPS = 12
# The colour noise (linear light) and the click noise (px) that weigh the two terms; the Huber threshold on colour.
COLOUR_SIGMA = 0.02
CLICK_SIGMA_PX = 1.0
HUBER = 2.0 * COLOUR_SIGMA
# The safety limit (module docstring).
MAX_CLICK_RMS_PX = 4.0
# The colour term's total weight, in samples (see refine_cameras).
EFFECTIVE_SAMPLES = 200.0
# Points both the photo and the others see, fewer than this: the photo is left as it is.
MIN_SHARED = 500


def _bilinear(img, u, v):
    """img (h, w, c) float32 at pixel positions (k,) (pixel centres at i + 0.5), clamped at the border: (k, c)
    float64 (cv2.remap, whose maps are images: the k points laid out in rows of _ROW)."""
    import cv2

    k = len(u)
    rows = -(-k // _ROW)
    mx = np.zeros(rows * _ROW, np.float32)
    my = np.zeros(rows * _ROW, np.float32)
    mx[:k] = u - 0.5
    my[:k] = v - 0.5
    out = cv2.remap(img, mx.reshape(rows, _ROW), my.reshape(rows, _ROW), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * _ROW, -1)[:k].astype(np.float64)


_ROW = 1024


def _with(camera, theta):
    """The camera with pose and focal length theta = (rvec 3, tvec 3, f)."""
    import cv2

    K = camera.K.copy()
    K[0, 0] = K[1, 1] = theta[6]
    R = cv2.Rodrigues(np.asarray(theta[:3], np.float64).reshape(3, 1))[0]
    return PhotoCamera(camera.name, camera.image_size, K, R, np.asarray(theta[3:6], np.float64).copy(),
                       camera.residuals_px, camera.inliers, camera.rms_px, camera.seconds)


def _theta(camera):
    import cv2

    return np.concatenate([cv2.Rodrigues(camera.rotation)[0].ravel(), camera.translation, [camera.focal_px]])


def _project(camera, X):
    """Pixels (k, 2) of points X (k, 3) and their Jacobian (k, 2, 7) against theta (rvec, tvec, f)."""
    import cv2

    theta = _theta(camera)
    px, jac = cv2.projectPoints(np.ascontiguousarray(X, np.float64), theta[:3], theta[3:6], camera.K, np.zeros(5))
    jac = jac.reshape(len(X), 2, -1)
    J = np.concatenate([jac[:, :, :6], (jac[:, :, 6] + jac[:, :, 7])[:, :, None]], axis=2)
    return px.reshape(-1, 2), J


class _Photo:
    """One photo at one blur level: its linear image, its gradients, and its clicked pairs (inliers)."""

    def __init__(self, image, sigma, pairs, camera):
        import cv2

        self.image = cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0 else image
        self.gx = np.ascontiguousarray(np.gradient(self.image, axis=1), np.float32)
        self.gy = np.ascontiguousarray(np.gradient(self.image, axis=0), np.float32)
        if pairs is not None and len(camera.inliers) == len(pairs.points_3d):
            keep = np.asarray(camera.inliers, bool)
            self.X, self.x = pairs.points_3d[keep], pairs.points_2d[keep]
        else:
            self.X, self.x = np.zeros((0, 3)), np.zeros((0, 2))


def _colours(cam, photo, S):
    """The photo's colour (k, 3) at the samples S (k, 3)."""
    px, _ = cam.project(S)
    return _bilinear(photo.image, px[:, 0], px[:, 1])


def _reads(cam, photo, S):
    """The photo's colour at the samples (k, 3), its gradient ((k, 3) in x and in y) and the projection's Jacobian
    (k, 2, 7) there."""
    px, J = _project(cam, S)
    return (_bilinear(photo.image, px[:, 0], px[:, 1]), _bilinear(photo.gx, px[:, 0], px[:, 1]),
            _bilinear(photo.gy, px[:, 0], px[:, 1]), J)


def _huber(r):
    a = np.abs(r) / COLOUR_SIGMA
    h = HUBER / COLOUR_SIGMA
    return np.where(a <= h, 0.5 * a * a, h * a - 0.5 * h * h)


def _total_cost(cams, levels, S, pairs, gains):
    """The colour disagreement of every pair over the samples both see (Huber, weighted) plus every photo's clicks."""
    reads = [_colours(c, ph, S) for c, ph in zip(cams, levels)]
    cost = 0.0
    for i, j, idx, w in pairs:
        r = reads[i][idx] * gains[i] - reads[j][idx] * gains[j]
        cost += float((w[:, None] * _huber(r)).sum())
    for c, ph in zip(cams, levels):
        if len(ph.X):
            e, _ = c.project(ph.X)
            cost += 0.5 * float((((e - ph.x) / CLICK_SIGMA_PX) ** 2).sum())
    return cost


def _joint_step(cams, levels, S, pairs, gains, mu):
    """One damped Gauss-Newton step on all the cameras at once (7 unknowns each). Returns (cameras, new cost, old
    cost, accepted)."""
    p = len(cams)
    reads = [_reads(c, ph, S) for c, ph in zip(cams, levels)]
    # d colour / d theta per photo and sample: gain * (gx du/dtheta + gy dv/dtheta), per channel.
    jac = [g[None, :, None] * (gx[:, :, None] * J[:, None, 0, :] + gy[:, :, None] * J[:, None, 1, :])
           for (_, gx, gy, J), g in zip(reads, gains)]
    A = np.zeros((7 * p, 7 * p))
    b = np.zeros(7 * p)
    for i, j, idx, w in pairs:
        r = reads[i][0][idx] * gains[i] - reads[j][0][idx] * gains[j]
        a = np.abs(r)
        irls = np.where(a <= HUBER, 1.0, HUBER / np.maximum(a, 1e-12)) * w[:, None] / COLOUR_SIGMA ** 2
        Ji, Jj = jac[i][idx], -jac[j][idx]
        si, sj = slice(7 * i, 7 * i + 7), slice(7 * j, 7 * j + 7)
        A[si, si] += np.einsum("kc,kcm,kcn->mn", irls, Ji, Ji)
        A[sj, sj] += np.einsum("kc,kcm,kcn->mn", irls, Jj, Jj)
        cross = np.einsum("kc,kcm,kcn->mn", irls, Ji, Jj)
        A[si, sj] += cross
        A[sj, si] += cross.T
        b[si] += np.einsum("kc,kcm,kc->m", irls, Ji, r)
        b[sj] += np.einsum("kc,kcm,kc->m", irls, Jj, r)
    for i, (c, ph) in enumerate(zip(cams, levels)):
        if len(ph.X):
            e, Je = _project(c, ph.X)
            si = slice(7 * i, 7 * i + 7)
            A[si, si] += np.einsum("kam,kan->mn", Je, Je) / CLICK_SIGMA_PX ** 2
            b[si] += np.einsum("kam,ka->m", Je, e - ph.x) / CLICK_SIGMA_PX ** 2
    # Levenberg-Marquardt on the scaled system (radians, metres and pixels differ by orders).
    scale = np.sqrt(np.maximum(np.diag(A), 1e-30))
    delta = -np.linalg.solve(A / np.outer(scale, scale) + mu * np.eye(7 * p), b / scale) / scale
    old = _total_cost(cams, levels, S, pairs, gains)
    moved = [_with(c, _theta(c) + delta[7 * i:7 * i + 7]) for i, c in enumerate(cams)]
    new = _total_cost(moved, levels, S, pairs, gains)
    return (moved, new, old, True) if new < old else (cams, old, old, False)


def refine_cameras(vertices: np.ndarray, faces: np.ndarray, photos: list[np.ndarray], cameras: list[PhotoCamera],
                   points: list[PhotoPoints] | None = None, samples: int = SAMPLES) -> tuple[list[PhotoCamera],
                                                                                          dict[str, Any]]:
    """Refine the cameras of photos (linear (h, w, 3) float32, core.texture.atlas.photo_linear) of the mesh
    (vertices (n, 3) m head frame, faces (m, 3)) by photo-consistency (module docstring). points: each photo's
    clicked pairs (the prior; None: none, the photos then align to each other only). Returns the cameras and a
    report per photo: shift_px (largest move of a projected sample), colour_rms before/after, click_rms_px
    before/after, steps, kept ("refined", "no overlap", or why the clicked camera was kept); and seconds.
    shift_px / shift_mean_px: the largest / mean move of the samples the photo sees."""
    t0 = time.perf_counter()
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    p = len(cameras)
    start = list(cameras)
    cams = list(cameras)
    area_mm2 = 0.5 * float(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())
    area_mm2 *= 1e6
    S, sf = sample_surface(V, F, per_mm2=samples / max(area_mm2, 1e-9), seed=7, include_vertices=False)
    N = face_normals(V, F)[sf]
    unit = score_unit(V, cams)
    pairs = points if points is not None else [None] * p
    report: list[dict[str, Any]] = [{"photo": c.name, "steps": 0, "kept": "no overlap"} for c in cams]
    if p < 2:
        return cams, {"per_photo": report, "seconds": time.perf_counter() - t0}
    for sigma in LEVELS_PX:
        levels = [_Photo(img, sigma, q, c) for img, q, c in zip(photos, pairs, start)]
        # Visibility and weights from the cameras at the start of the level: they move by a pixel or two at most.
        views = [photo_view(V, F, c) for c in cams]
        seen = [sample_photo(S, N, levels[i].image, cams[i], views[i], unit) for i in range(p)]
        gains, _ = level_gains(np.stack([s[0] for s in seen], axis=1), np.stack([s[1] for s in seen], axis=1))
        overlaps = []
        for i in range(p):
            for j in range(i + 1, p):
                idx = np.flatnonzero((seen[i][1] > 0) & (seen[j][1] > 0))
                if len(idx) < MIN_SHARED:
                    continue
                # Both sides' reliability: a sample either photo sees at a grazing angle or near an edge weighs
                # little. Neighbouring samples' residuals are not independent (one blurred edge spans many): each
                # pair counts as EFFECTIVE_SAMPLES samples, so the clicks keep their say in where the set sits.
                both = seen[i][1][idx].astype(np.float64) * seen[j][1][idx]
                overlaps.append((i, j, idx, both * (EFFECTIVE_SAMPLES / both.sum())))
                report[i]["kept"] = report[j]["kept"] = "refined"
        if not overlaps:
            break
        mu = 1e-3
        for _ in range(STEPS):
            moved, new, old, ok = _joint_step(cams, levels, S, overlaps, gains, mu)
            for r in report:
                r["steps"] += 1
            if ok:
                cams = moved
                mu = max(mu / 3.0, 1e-6)
                if old - new < 1e-5 * old:
                    break
            else:
                mu *= 10.0
    # Safety: its clicks; and how far each photo moved over the samples it sees.
    for i in range(p):
        if report[i]["kept"] != "refined":
            continue
        seen_i = sample_photo(S, N, photos[i], start[i], photo_view(V, F, start[i]), unit)[1] > 0
        a, _ = start[i].project(S[seen_i])
        b, _ = cams[i].project(S[seen_i])
        shift = np.linalg.norm(a - b, axis=1)
        report[i]["shift_px"] = float(shift.max()) if len(shift) else 0.0
        report[i]["shift_mean_px"] = float(shift.mean()) if len(shift) else 0.0
        q = pairs[i]
        if q is not None and len(start[i].inliers) == len(q.points_3d):
            keep = np.asarray(start[i].inliers, bool)
            e0 = np.linalg.norm(start[i].project(q.points_3d[keep])[0] - q.points_2d[keep], axis=1)
            e1 = np.linalg.norm(cams[i].project(q.points_3d[keep])[0] - q.points_2d[keep], axis=1)
            report[i]["click_rms_px"] = [float(np.sqrt(np.mean(e0 ** 2))), float(np.sqrt(np.mean(e1 ** 2)))]
            if float(np.sqrt(np.mean(e1 ** 2))) > MAX_CLICK_RMS_PX:
                cams[i] = start[i]
                report[i]["kept"] = f"clicked camera (refined clicks off by {np.sqrt(np.mean(e1 ** 2)):.1f} px RMS)"
    return cams, {"per_photo": report, "seconds": time.perf_counter() - t0}
