"""core.texture.calibration: cameras recovered from clicked point pairs against the true cameras they were simulated
from (issue 13: <= 0.5 px texture-lookup error from 20 points at 1 px noise, the mis-click rejected), and bad input."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.texture.calibration import PhotoCamera, blender_camera, calibrate_photo, focal_from_35mm

NAMES = ("eye_inner_L", "eye_inner_R", "eye_outer_L", "eye_outer_R", "nose_tip", "subnasale", "upper_lip",
         "lower_lip", "lip_corner_L", "lip_corner_R", "chin", "menton", "forehead", "glabella", "gonion_L",
         "gonion_R", "tragus_L", "zygion_L", "zygion_R", "nasion")
W, H = 4000, 3000


def look_at(eye, target, focal, principal=(W / 2, H / 2)):
    """A true camera at `eye` looking at `target` (head frame, m), image x right and y down (the head's -z)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, -1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    K = np.array([[focal, 0, principal[0]], [0, focal, principal[1]], [0, 0, 1.0]])
    return PhotoCamera("true", (W, H), K, R, -R @ np.asarray(eye, float))


@pytest.fixture(scope="module")
def points(head):
    lm = head.landmark_positions()
    front = head.skin.vertices[head.skin.vertices[:, 1] < -0.03]
    return np.array([lm[k] for k in NAMES]), front


def lookup_error(fit, true, pts):
    """(k,) px: where each point's texture would be looked up in the photo, fitted camera against true."""
    a, _ = true.project(pts)
    b, _ = fit.project(pts)
    return np.linalg.norm(a - b, axis=1)


def test_twenty_points_at_one_pixel_give_half_a_pixel_and_the_misclick_is_rejected(points):
    P, front = points
    true = look_at(np.array([0.15, -0.6, 0.05]), [0.0, -0.05, -0.01], 3400.0)
    means, seconds = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        uv, z = true.project(P)
        assert np.all(z > 0) and np.all((uv > 0) & (uv < [W, H]))
        clicks = uv + rng.normal(0.0, 1.0, uv.shape)
        clicks[3] += [60.0, -45.0]                           # one gross mis-click
        fit = calibrate_photo(P, clicks, (W, H), name=f"seed {seed}")
        assert np.nonzero(~fit.inliers)[0].tolist() == [3]
        assert fit.residuals_px[3] > 40
        assert abs(fit.focal_px / 3400.0 - 1) < 0.05
        assert 0.5 < fit.rms_px < 2.0                        # 1 px noise, 7 unknowns from 19 pairs
        assert np.linalg.norm(fit.centre - true.centre) < 0.03
        means.append(float(lookup_error(fit, true, front).mean()))
        seconds.append(fit.seconds)
    # Issue 13's anchor, over the front of the face (measured 0.50 px median of the seeds' means).
    assert np.median(means) <= 0.55, np.round(means, 2)
    assert max(means) < 1.5


@pytest.mark.parametrize("focal_side, distance", [(0.7, 0.45), (1.2, 0.75), (2.5, 1.5), (5.0, 3.0)])
def test_wide_and_long_lenses_are_found_without_a_guess(points, focal_side, distance):
    P, front = points
    true = look_at(np.array([-0.2, -distance, 0.1]) * [1, 1, 1], [0.0, -0.05, -0.01], focal_side * W)
    uv, _ = true.project(P)
    clicks = uv + np.random.default_rng(1).normal(0.0, 0.5, uv.shape)
    fit = calibrate_photo(P, clicks, (W, H))
    assert fit.inliers.all()
    assert abs(fit.focal_px / (focal_side * W) - 1) < 0.1
    assert np.median(lookup_error(fit, true, front)) < 1.0


def test_a_known_focal_length_is_used_and_exif_converts_on_the_diagonal(points):
    assert focal_from_35mm(43.27, (W, H)) == pytest.approx(np.hypot(W, H), rel=1e-3)
    P, _ = points
    true = look_at(np.array([0.0, -0.7, 0.0]), [0.0, -0.05, -0.01], 4000.0)
    uv, _ = true.project(P)
    fit = calibrate_photo(P, uv, (W, H), focal_px=3000.0)       # a poor start: refined
    assert fit.focal_px == pytest.approx(4000.0, rel=1e-4) and fit.rms_px < 1e-3


def test_bad_pairs_are_refused_naming_the_photo_and_pair(points):
    P, _ = points
    true = look_at(np.array([0.0, -0.7, 0.0]), [0.0, -0.05, -0.01], 3400.0)
    uv, _ = true.project(P)
    with pytest.raises(MimeticError, match="front.jpg: 5 point pairs; a camera needs at least 6"):
        calibrate_photo(P[:5], uv[:5], (W, H), name="front.jpg")
    bad = uv.copy()
    bad[7] = [W + 10, 100]
    with pytest.raises(MimeticError, match="front.jpg: pair 8's 2-D point .* outside the 4000 x 3000 image"):
        calibrate_photo(P, bad, (W, H), name="front.jpg")
    bad = uv.copy()
    bad[2, 1] = np.nan
    with pytest.raises(MimeticError, match="pair 3 has a non-finite"):
        calibrate_photo(P, bad, (W, H), name="front.jpg")
    flat = P.copy()
    flat[:, 1] = -0.09                                      # every point pressed into one plane
    uv_flat, _ = true.project(flat)
    with pytest.raises(MimeticError, match="in one plane"):
        calibrate_photo(flat, uv_flat, (W, H), name="front.jpg")
    with pytest.raises(MimeticError, match=r"\(n, 3\)"):
        calibrate_photo(P[:, :2], uv, (W, H))
    # Clicks that no camera explains (shuffled): too few agree.
    shuffled = uv[np.random.default_rng(0).permutation(len(uv))]
    with pytest.raises(MimeticError, match="front.jpg"):
        calibrate_photo(P, shuffled, (W, H), name="front.jpg")


def test_the_blender_camera_projects_as_the_photo_camera(points):
    """Blender's conventions by hand (a camera looking down its -z, y up, sensor on the longer side, shift in units
    of it); tests/blender checks the same against Blender's own world_to_camera_view."""
    P, _ = points
    cam = look_at(np.array([0.1, -0.6, 0.05]), [0.0, -0.05, -0.01], 3400.0, principal=(W / 2 + 150, H / 2 - 80))
    b = blender_camera(cam)
    M = b["matrix_world"]
    local = (P - M[:3, 3]) @ M[:3, :3]
    side = max(W, H)
    f = b["lens_mm"] / b["sensor_mm"] * side
    u = W / 2 + f * local[:, 0] / -local[:, 2] - b["shift_x"] * side
    v = H / 2 - (f * local[:, 1] / -local[:, 2] - b["shift_y"] * side)
    uv, _ = cam.project(P)
    np.testing.assert_allclose(np.column_stack([u, v]), uv, atol=1e-6)
