"""core.texture.texturing: the whole photo route on the LPS head with its production UVs - pairs clicked with 1 px
noise and a mis-click per photo, cameras calibrated from them, the bake compared with the bake through the true
cameras (issue 13: within 0.7 dB), the re-bake of stored cameras onto an edited mesh, and a photo set that does not
show the face refused."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.texture.atlas import bake_atlas
from mimetic.core.texture.calibration import camera_from_record, camera_record
from mimetic.core.texture.texturing import rebake, texture_from_photos
from tests.core.photo_render import clicks, lps_uv_head, psnr, render, ring_of_cameras, synthetic_texture

RES = 512


@pytest.fixture(scope="module")
def scene(shared_data):
    V, F, UV = lps_uv_head(shared_data)
    tex = synthetic_texture(RES, seed=5)
    cams = ring_of_cameras(V.mean(axis=0), size=(900, 1200), focal=2400.0)
    photos = {c.name: (np.clip(render(V, F, UV, tex, c), 0, 1) * 255 + 0.5).astype(np.uint8) for c in cams}
    infos = {c.name: {"size": c.image_size, "focal_35mm": None} for c in cams}
    return V, F, UV, tex, cams, photos, infos


def test_clicked_pairs_bake_within_a_fraction_of_a_db_of_the_true_cameras(scene):
    V, F, UV, tex, cams, photos, infos = scene
    rng = np.random.default_rng(11)
    points = [clicks(V, F, c, rng) for c in cams]
    got = texture_from_photos(V, F, UV, photos, infos, points, RES)
    true = bake_atlas(V, F, UV, [photos[c.name] for c in cams], cams, RES)
    for rep, q in zip(got.report["calibration"], points):
        assert rep["rejected"] == [q.labels[3]], rep                 # the mis-click, and only it
        assert rep["rms_px"] < 1.6
    mask = true.covered & got.atlas.covered
    ours, ideal = psnr(got.atlas.image, tex, mask), psnr(true.image, tex, mask)
    assert ideal > 33.0
    assert ours > ideal - 0.7, (ours, ideal)
    assert got.report["unused_photos"] == []
    assert got.report["uv_source"] == "the mesh's own"


def subdivided(V, F, UV):
    """Each triangle split into four at its edge midpoints (vertices per face, not shared), UVs likewise: another
    mesh of the same surface with the same texture mapping."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
    ua, ub, uc = UV[:, 0], UV[:, 1], UV[:, 2]
    uab, ubc, uca = (ua + ub) / 2, (ub + uc) / 2, (uc + ua) / 2
    tris = [(a, ab, ca, ua, uab, uca), (ab, b, bc, uab, ub, ubc), (ca, bc, c, uca, ubc, uc),
            (ab, bc, ca, uab, ubc, uca)]
    Vs = np.concatenate([np.stack(t[:3], axis=1) for t in tris]).reshape(-1, 3)
    UVs = np.concatenate([np.stack(t[3:], axis=1) for t in tris])
    return Vs, np.arange(len(Vs)).reshape(-1, 3), UVs


def test_stored_cameras_rebake_onto_an_edited_mesh(scene):
    V, F, UV, tex, cams, photos, infos = scene
    stored = [camera_from_record(camera_record(c)) for c in cams]
    for a, b in zip(stored, cams):
        assert np.allclose(a.project(V)[0], b.project(V)[0])
    # The edit: the head re-meshed (every triangle split in four, the faces' order reversed) - the same surface, so
    # the stored cameras must give the same texture with no new clicks.
    V2, F2, UV2 = subdivided(V, F, UV)
    order = np.arange(len(F2))[::-1]
    again = rebake(V2, F2[order], UV2[order], [photos[c.name] for c in cams], stored, RES)
    first = rebake(V, F, UV, [photos[c.name] for c in cams], stored, RES)
    mask = again.atlas.covered & first.atlas.covered
    assert psnr(first.atlas.image, tex, mask) > 36.0
    assert psnr(again.atlas.image, tex, mask) > psnr(first.atlas.image, tex, mask) - 0.3
    assert again.atlas.covered.mean() == pytest.approx(first.atlas.covered.mean(), abs=0.01)


def test_photos_that_miss_the_face_are_refused(scene):
    V, F, UV, tex, cams, photos, infos = scene
    back = [c for c in cams if c.name == "back"]
    with pytest.raises(MimeticError, match=r"the photos \(back\) show \d+% of the front of the head"):
        rebake(V, F, UV, [photos["back"]], back, RES)
    rng = np.random.default_rng(1)
    q = clicks(V, F, cams[0], rng)
    with pytest.raises(MimeticError, match="front: the pairs name this photo but it is not among the photos given"):
        texture_from_photos(V, F, UV, {}, {}, [q], RES)
    with pytest.raises(MimeticError, match="not a stored photo camera"):
        camera_from_record({"name": "x"}, "head 'H'")
    bad = camera_record(cams[0])
    bad["rotation"] = np.eye(3).tolist()[:2] + [[0, 0, 2]]
    with pytest.raises(MimeticError, match="the stored camera of 'front' is not a valid camera"):
        camera_from_record(bad)
