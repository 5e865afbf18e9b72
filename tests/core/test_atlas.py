"""core.texture.atlas: photos rendered from known cameras (tests/core/photo_render.py, an independent renderer going
the other way, photo pixel to texel) baked back onto the UV layout and compared with the texture they were rendered
from; texel visibility against a ray cast; colour levelling against a known exposure; hole filling; bad input."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.proximity import build_bvh, ray_hits
from mimetic.core.texture.atlas import bake_atlas, fill_holes, level_gains, linear_to_srgb, photo_linear, srgb_to_linear
from tests.core.photo_render import look_at, lps_uv_head, psnr, render, ring_of_cameras, synthetic_texture

RES = 512


def as_uint8(photo):
    return (np.clip(photo, 0, 1) * 255 + 0.5).astype(np.uint8)


@pytest.fixture(scope="module")
def lps(shared_data):
    V, F, UV = lps_uv_head(shared_data)
    tex = synthetic_texture(RES, seed=3)
    cams = ring_of_cameras(V.mean(axis=0))
    photos = [as_uint8(render(V, F, UV, tex, c)) for c in cams]
    return V, F, UV, tex, cams, photos


def test_a_flat_card_photographed_square_on_comes_back_as_its_texture():
    # A 0.2 m card in the x-z plane facing -y, subdivided, UV = its own coordinates; one photo at ~1.3 px per texel.
    n = 9
    g = np.linspace(0, 1, n)
    u, v = np.meshgrid(g, g)
    V = np.column_stack([(u.ravel() - 0.5) * 0.2, np.zeros(n * n), (v.ravel() - 0.5) * 0.2])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    uvv = np.column_stack([u.ravel(), v.ravel()])
    UV = uvv[F]
    tex = synthetic_texture(256, seed=1)
    cam = look_at((0.0, -0.6, 0.0), (0.0, 0.0, 0.0), 1000.0, (420, 420), "square")
    photo = render(V, F, UV, tex, cam, supersample=3)
    atlas = bake_atlas(V, F, UV, [as_uint8(photo)], [cam], 256, fill=False)
    cov = atlas.covered
    # All but the texels along the card's silhouette (the feather's last pixels) are seen.
    assert cov.mean() > 0.96, cov.mean()
    assert psnr(atlas.image, tex, cov) > 34.0
    assert atlas.report["per_photo"][0]["share"] == pytest.approx(cov.mean(), abs=1e-9)
    # The paper's winner-take-all rule agrees exactly with one photo.
    only = bake_atlas(V, F, UV, [as_uint8(photo)], [cam], 256, sharpness=None, fill=False)
    assert np.abs(only.image - atlas.image)[cov].max() < 1e-5


def test_four_photos_of_the_lps_head_bake_back_to_the_true_texture(lps):
    V, F, UV, tex, cams, photos = lps
    atlas = bake_atlas(V, F, UV, photos, cams, RES)
    r = atlas.report
    assert r["covered_fraction"] > 0.8, r["covered_fraction"]
    score = psnr(atlas.image, tex, atlas.covered)
    assert score > 36.0, score
    # Identical renders need no levelling: every gain within 1%.
    assert np.allclose(r["gains"], 1.0, atol=0.01), r["gains"]
    assert sum(p["share"] for p in r["per_photo"]) == pytest.approx(r["covered_fraction"], abs=1e-9)
    assert np.isfinite(atlas.image).all() and atlas.image.min() >= 0 and atlas.image.max() <= 1
    # Every texel is filled (pull-push) - the layout's unseen ones and the space between the charts.
    best = bake_atlas(V, F, UV, photos, cams, RES, sharpness=None)
    assert psnr(best.image, tex, best.covered) > 35.5


def test_a_texel_counts_for_a_photo_when_a_ray_from_the_camera_reaches_it(lps):
    V, F, UV, tex, cams, photos = lps
    cam = cams[1]                                         # from the side: the nose and the ear hide parts
    atlas = bake_atlas(V, F, UV, [photos[1]], [cam], RES, fill=False)
    # Brute force: texel centres inside UV triangles, their 3-D points, a ray from the camera centre to each.
    rng = np.random.default_rng(0)
    jj, ii = rng.integers(0, RES, 4000), rng.integers(0, RES, 4000)
    q = np.column_stack([(ii + 0.5) / RES, (jj + 0.5) / RES])
    a, b, c = UV[:, 0], UV[:, 1], UV[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(area) > 1e-14
    pts, keep = [], []
    for k, x in enumerate(q):
        w1 = ((x[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (x[1] - a[:, 1])) / np.where(ok, area, 1)
        w2 = ((b[:, 0] - a[:, 0]) * (x[1] - a[:, 1]) - (x[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / np.where(ok, area, 1)
        hit = np.flatnonzero(ok & (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1))
        if len(hit) == 1:
            f = hit[0]
            pts.append((1 - w1[f] - w2[f]) * V[F[f, 0]] + w1[f] * V[F[f, 1]] + w2[f] * V[F[f, 2]])
            keep.append(k)
    P = np.array(pts)
    keep = np.array(keep)
    d = P - cam.centre
    dist = np.linalg.norm(d, axis=1)
    t, face = ray_hits(V, F, np.repeat(cam.centre[None], len(P), 0), d / dist[:, None], bvh=build_bvh(V, F))
    uvp, z = cam.project(P)
    w, h = cam.image_size
    inside = (z > 0) & (uvp[:, 0] >= 0) & (uvp[:, 0] < w) & (uvp[:, 1] >= 0) & (uvp[:, 1] < h)
    # Seen by the ray: nothing nearer than 1 mm before the point, and the face it lies on faces the camera.
    n = np.cross(V[F[face, 1]] - V[F[face, 0]], V[F[face, 2]] - V[F[face, 0]])
    facing = np.einsum("ij,ij->i", n, -d) > 0
    by_ray = inside & (t >= dist - 1e-3) & facing
    baked = atlas.covered[jj[keep], ii[keep]]
    agree = float((by_ray == baked).mean())
    assert len(keep) > 2000 and by_ray.sum() > 500
    # A photo never lends colour to a texel it did not see (measured 0.08%: the slant allowance at grazing angles);
    # it gives up a few it did see, on the last pixels before a silhouette or an occlusion edge where the feather is
    # zero (measured 3.5% of the texels).
    assert (baked & ~by_ray).mean() < 0.003
    assert agree > 0.95, agree


def test_levelling_recovers_a_darker_warmer_photo(lps):
    V, F, UV, tex, cams, photos = lps
    lin = [srgb_to_linear(p / 255.0) for p in photos]
    scale = np.array([0.7, 0.63, 0.56])                   # the side photo under-exposed and warmer
    off = photos.copy()
    off[1] = as_uint8(linear_to_srgb(lin[1] * scale))
    atlas = bake_atlas(V, F, UV, off, cams, RES)
    g = np.array(atlas.report["gains"])
    # gain_side * scale = gain_front: the ratio of the gains undoes the exposure within 2%.
    assert np.allclose(g[1] / g[0], 1 / scale, rtol=0.02), g[1] / g[0]
    assert np.allclose(g[2] / g[0], 1.0, rtol=0.02)
    flat = bake_atlas(V, F, UV, off, cams, RES, level=False)
    # Levelled, the atlas is one exposure; the gauge keeps the photos' mean, so compare after the front's gain.
    levelled = psnr(linear_to_srgb(srgb_to_linear(atlas.image) / g[0]), tex, atlas.covered)
    assert levelled > psnr(flat.image, tex, flat.covered) + 8.0
    assert levelled > 36.0


def test_level_gains_on_synthetic_overlaps():
    rng = np.random.default_rng(2)
    s, p = 5000, 3
    base = rng.uniform(0.05, 0.9, (s, 3))
    truth = np.array([[1.0, 1.0, 1.0], [0.5, 0.6, 0.7], [1.3, 1.2, 1.1]])
    colours = (base[:, None, :] * truth[None]).astype(np.float32)
    weights = np.ones((s, p), np.float32)
    gains, rep = level_gains(colours, weights)
    levelled = gains * truth
    assert np.allclose(levelled / levelled[0], 1.0, atol=1e-4)
    # The gauge: the log gains average to zero (equal coverage here).
    assert np.allclose(np.log(gains).mean(axis=0), 0.0, atol=1e-6)
    assert len(rep["pairs"]) == 3
    # A photo that overlaps no other keeps gain 1.
    weights[:, 2] = 0.0
    gains, rep = level_gains(colours, weights)
    assert np.allclose(gains[2], 1.0) and len(rep["pairs"]) == 1


def test_fill_holes_keeps_known_texels_and_fills_smoothly():
    y, x = np.mgrid[0:64, 0:96].astype(np.float32)
    ramp = np.stack([x / 95, y / 63, 0.5 + 0 * x], axis=2).astype(np.float32)
    known = np.ones((64, 96), bool)
    known[20:40, 30:70] = False
    out = fill_holes(ramp, known)
    assert np.array_equal(out[known], ramp[known])
    # Inside the hole: within the ramp's range and near the linear interpolation.
    assert np.isfinite(out).all()
    assert np.abs(out[~known] - ramp[~known]).max() < 0.08
    const = np.full((33, 17, 3), 0.3, np.float32)
    k2 = np.zeros((33, 17), bool)
    k2[5, 5] = True
    assert np.allclose(fill_holes(const, k2), 0.3, atol=1e-6)
    assert np.array_equal(fill_holes(const, np.zeros((33, 17), bool)), const)


def test_srgb_round_trip():
    x = np.linspace(0, 1, 10001).astype(np.float32)
    assert np.abs(linear_to_srgb(srgb_to_linear(x)) - x).max() < 1e-5
    assert linear_to_srgb(np.array([-1.0, 2.0], np.float32)).tolist() == [0.0, 1.0]


def test_bad_input_is_refused_naming_the_photo():
    V = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0, 0.1]], float)
    F = np.array([[0, 1, 2]])
    UV = np.array([[[0, 0], [1, 0], [0, 1]]], float)
    cam = look_at((0.03, -0.5, 0.03), (0.03, 0, 0.03), 800.0, (64, 48), "front.jpg")
    ok = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(MimeticError, match="2 photos for 1 cameras"):
        bake_atlas(V, F, UV, [ok, ok], [cam])
    with pytest.raises(MimeticError, match=r"per face corner, shape \(1, 3, 2\)"):
        bake_atlas(V, F, UV[:, :, :1], [ok], [cam])
    with pytest.raises(MimeticError, match="non-finite coordinates"):
        bake_atlas(V, F, UV * np.nan, [ok], [cam])
    with pytest.raises(MimeticError, match="resolution 8"):
        bake_atlas(V, F, UV, [ok], [cam], 8)
    with pytest.raises(MimeticError, match="front.jpg: the photo is 32 x 48 px but its camera was calibrated for 64"):
        bake_atlas(V, F, UV, [ok[:, :32]], [cam])
    with pytest.raises(MimeticError, match="front.jpg: not an RGB image"):
        bake_atlas(V, F, UV, [np.zeros(10)], [cam])
    with pytest.raises(MimeticError, match="front.jpg: 20000 x 20000 px is more than"):
        photo_linear(np.broadcast_to(np.zeros((1, 1, 3), np.uint8), (20000, 20000, 3)), "front.jpg")
    with pytest.raises(MimeticError, match="pixel type int32"):
        photo_linear(np.zeros((4, 4, 3), np.int32), "x.png")
    # Grey, 16-bit and alpha photos are taken as they are.
    assert photo_linear(np.full((4, 4), 255, np.uint8)).shape == (4, 4, 3)
    assert photo_linear(np.full((4, 4, 4), 65535, np.uint16))[0, 0].tolist() == [1.0, 1.0, 1.0]
