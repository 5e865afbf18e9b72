"""Photo texture in Blender (addon.texture, the operators, `mimetic bake-texture`): the test renderer agrees with
Cycles (so the core tests' photos are what Blender would take), the generic head textured from rendered photos and
clicked pairs through the CLI, what the scene gets (UV layer, image, material, cameras, the record), the re-bake, and
bad input that leaves the head as it was."""

import json

import cv2
import numpy as np
import pytest

from tests.core.photo_render import clicks, look_at, psnr, render, ring_of_cameras, synthetic_texture


def test_the_test_renderer_agrees_with_cycles(addon, tmp_path):
    from tests.benchmarks.texture import blender_render

    # A bent card (two planes at an angle) with a UV grid; one photo from the side.
    g = np.linspace(0, 1, 7)
    u, v = np.meshgrid(g, g)
    x = (u.ravel() - 0.5) * 0.2
    V = np.column_stack([x, np.abs(x) * 0.6, (v.ravel() - 0.5) * 0.2])
    idx = np.arange(49).reshape(7, 7)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    UV = np.column_stack([u.ravel(), v.ravel()])[F]
    tex = synthetic_texture(256, seed=2)
    cam = look_at((0.12, -0.5, 0.05), (0.0, 0.0, 0.0), 700.0, (240, 180), "side")
    (cycles,) = blender_render(V, F, UV, tex, [cam])
    ours = render(V, F, UV, tex, cam, supersample=4, background=(0, 0, 0))
    mask = render(V, F, UV, np.ones((4, 4, 3), np.float32), cam, background=(0, 0, 0))[:, :, 0] > 0.99
    mask = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert mask.sum() > 5000
    same = psnr(cycles / 255.0, ours, mask)
    # Measured 51 dB on the LPS head; half a pixel of shift costs ~12 dB, so this pins the pixel convention too.
    assert same > 40.0, same
    shifted = cv2.warpAffine(ours.astype(np.float32), np.float32([[1, 0, 0.5], [0, 1, 0]]), (240, 180))
    assert psnr(cycles / 255.0, shifted, mask) < same - 3.0


@pytest.fixture
def photo_set(addon, generic, tmp_path):
    """The generic head (with its UV layout) wearing a known texture, photographed by our renderer from four sides;
    clicks on its landmarks with 1 px noise and one mis-click per photo, as a pairs file; the head in a .blend."""
    from mimetic.addon.scene import head_root_of, write_head

    V, F = generic.skin.vertices, np.asarray(generic.skin.faces, np.int64)
    UV = generic.skin.uv
    assert UV is not None, "the generic head has a UV layout"
    tex = synthetic_texture(512, seed=4)
    cams = ring_of_cameras(V.mean(axis=0), size=(600, 800), focal=1800.0)
    folder = tmp_path / "photos"
    folder.mkdir()
    rng = np.random.default_rng(0)
    lm = generic.landmark_positions()
    doc = {"photos": []}
    for cam in cams:
        photo = render(V, F, UV, tex, cam)
        cv2.imwrite(str(folder / f"{cam.name}.png"), (np.clip(photo, 0, 1) * 255 + 0.5).astype(np.uint8)[:, :, ::-1])
        q = clicks(V, F, cam, rng, named=lm)
        doc["photos"].append({"file": f"{cam.name}.png", "pairs": [
            {"landmark": k, "px": x.tolist()} if k in lm else {"point": X.tolist(), "px": x.tolist()}
            for k, X, x in zip(q.labels, q.points_3d, q.points_2d)]})
    points = tmp_path / "pairs.json"
    points.write_text(json.dumps(doc))
    skin = head_root_of(write_head(generic))
    blend = tmp_path / "head.blend"
    addon.ops.wm.save_as_mainfile(filepath=str(blend))
    return {"skin": skin.name, "blend": blend, "photos": folder, "points": points, "texture": tex, "UV": UV,
            "tmp": tmp_path, "V": V, "F": F, "landmarks": lm}


def test_bake_texture_from_the_cli_textures_the_generic_head(addon, photo_set):
    from mimetic.addon.cli import main

    s = photo_set
    out = s["tmp"] / "textured.blend"
    report = s["tmp"] / "texture.json"
    code = main(["bake-texture", "--head", str(s["blend"]), "--photos", str(s["photos"]), "--points", str(s["points"]),
                 "--resolution", "512", "--out", str(out), "--json", str(report)])
    assert code == 0
    r = json.loads(report.read_text())
    cal = r["texture"]["calibration"]
    assert len(cal) == 4 and all(len(c["rejected"]) == 1 for c in cal)
    assert r["uv"] == "the mesh's" and not r["packed"]
    png = r["image_path"]
    assert png and (s["tmp"] / png.split("/")[-1]).is_file()
    addon.ops.wm.open_mainfile(filepath=str(out))
    skin = addon.data.objects[s["skin"]]
    mat = skin.data.materials[0]
    assert mat.name == r["material"]
    tex_node = next(n for n in mat.node_tree.nodes if n.type == 'TEX_IMAGE')
    assert tex_node.outputs["Color"].links[0].to_socket.name == "Base Color"
    img = tex_node.image
    assert tuple(img.size) == (512, 512)
    pixels = np.empty(512 * 512 * 4, np.float32)
    img.pixels.foreach_get(pixels)
    baked = pixels.reshape(512, 512, 4)[:, :, :3]
    # The same bake in core, from the same files: Blender's image is it (to the PNG's 8 bits, and the float32 of
    # Blender's mesh, which can flip a texel's visibility at a silhouette), and over the texels the photos saw it is
    # the texture the photos were rendered from.
    from mimetic.core.io.photos import read_photo, read_photo_points
    from mimetic.core.texture.texturing import texture_from_photos

    head_lm = s["landmarks"]
    points = read_photo_points(s["points"], head_lm)
    photos = {q.file: read_photo(s["photos"] / q.file) for q in points}
    core = texture_from_photos(s["V"], s["F"], s["UV"], {k: v[0] for k, v in photos.items()},
                               {k: v[1] for k, v in photos.items()}, points, 512)
    diff = np.abs(baked - core.atlas.image)
    assert np.percentile(diff, 99.5) < 2.0 / 255 and psnr(baked, core.atlas.image, np.ones((512, 512), bool)) > 45
    assert psnr(core.atlas.image, s["texture"], core.atlas.covered) > 33.0
    assert r["texture"]["bake"]["covered_fraction"] == pytest.approx(core.atlas.report["covered_fraction"], abs=1e-3)
    # The old material is kept, the cameras are there, looking where the photos did.
    assert addon.data.materials[r["previous_material"]].use_fake_user
    assert sorted(r["cameras"]) == sorted(f"photo {n}.png" for n in ("front", "left", "right", "back"))
    record = json.loads(skin["mimetic_photo_texture"])
    assert len(record["cameras"]) == 4 and record["image"] == img.name


def test_rebake_and_bad_input_leave_the_head_as_it_was(addon, photo_set):
    from mimetic.addon import texture
    from mimetic.core.errors import MimeticError

    s = photo_set
    addon.ops.wm.open_mainfile(filepath=str(s["blend"]))
    skin = addon.data.objects[s["skin"]]
    before = (skin.data.materials[0].name, len(addon.data.images), len(addon.data.materials),
              len(addon.data.objects), skin.get("mimetic_photo_texture"))
    bad = json.loads(s["points"].read_text())
    bad["photos"][0]["file"] = "missing.png"
    (s["tmp"] / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(MimeticError, match="photo 'missing.png' is not among the photos"):
        texture.bake_photo_texture(skin, str(s["photos"]), str(s["tmp"] / "bad.json"), resolution=256)
    bad = json.loads(s["points"].read_text())
    bad["photos"] = [p for p in bad["photos"] if p["file"] == "back.png"]
    (s["tmp"] / "back.json").write_text(json.dumps(bad))
    with pytest.raises(MimeticError, match=r"show \d+% of the front of the head"):
        texture.bake_photo_texture(skin, str(s["photos"]), str(s["tmp"] / "back.json"), resolution=256)
    with pytest.raises(MimeticError, match="has no photo texture to re-bake"):
        texture.rebake_photo_texture(skin)
    after = (skin.data.materials[0].name, len(addon.data.images), len(addon.data.materials),
             len(addon.data.objects), skin.get("mimetic_photo_texture"))
    assert after == before
    # Baked, then re-baked through the stored cameras: the same image, the same pixels.
    report = texture.bake_photo_texture(skin, str(s["photos"]), str(s["points"]), resolution=256)
    img = addon.data.images[report["image"]]
    first = np.empty(256 * 256 * 4, np.float32)
    img.pixels.foreach_get(first)
    again = texture.rebake_photo_texture(skin)
    assert again["image"] == img.name
    second = np.empty(256 * 256 * 4, np.float32)
    img.pixels.foreach_get(second)
    assert np.abs(first - second).max() < 1e-5
    # The operators are registered and undoable.
    assert "UNDO" in addon.types.MIMETIC_OT_bake_photo_texture.bl_options
    addon.context.view_layer.objects.active = skin
    assert addon.ops.mimetic.rebake_photo_texture.poll()
    assert addon.ops.mimetic.rebake_photo_texture() == {'FINISHED'}


def test_pairs_picked_in_the_image_editor_bake_like_a_pairs_file(addon, photo_set):
    from mimetic.addon import texture
    from mimetic.addon.photo_pairs import PhotoPairPicker, export_pairs, import_pairs, view_to_pixel
    from mimetic.core.errors import MimeticError

    s = photo_set
    addon.ops.wm.open_mainfile(filepath=str(s["blend"]))
    skin = addon.data.objects[s["skin"]]
    doc = json.loads(s["points"].read_text())
    with pytest.raises(MimeticError, match="has no pairs clicked on photos"):
        texture.bake_photo_texture(skin)
    # The landmark pairs of the front and the two sides, entered as the pick tool takes them.
    picked = {}
    for entry in doc["photos"][:3]:
        image = addon.data.images.load(str(s["photos"] / entry["file"]))
        picker = PhotoPairPicker(skin, image)
        assert picker.current == "eye_inner_L"                   # the first of PAIR_ORDER the head has
        pairs = [p for p in entry["pairs"] if "landmark" in p]
        for p in pairs:
            picker.select(p["landmark"])
            assert picker.pick(p["px"])[0] == p["landmark"]
        assert picker.pick((-5.0, 10.0)) is None                  # outside the photo: nothing set
        picked[entry["file"]] = {p["landmark"]: p["px"] for p in pairs}
        # Redo and delete: the list stays numbered, the deleted name is asked next.
        name = pairs[0]["landmark"]
        assert picker.remove(name) and picker.current == name and not picker.remove(name)
        picker.pick(pairs[0]["px"])
        assert {q.name for q in picker.entry.pairs} == set(picked[entry["file"]])
    w, h = image.size
    assert view_to_pixel(image, (0.25, 0.75)) == (0.25 * w, 0.25 * h)
    report = texture.bake_photo_texture(skin, resolution=256)
    cal = {c["photo"]: c for c in report["texture"]["calibration"]}
    assert {k: cal[k]["pairs"] for k in picked} == {k: len(v) for k, v in picked.items()}
    # The panels (drawn into a recording layout: background Blender draws nothing): the last photo's pairs, numbered,
    # each with its residual from the bake; the texture's cameras.
    from types import SimpleNamespace

    from tests.blender.test_landmarks import Layout

    layout = Layout()
    ctx = SimpleNamespace(active_object=skin, space_data=SimpleNamespace(image=image))
    assert addon.types.MIMETIC_PT_photo_pairs.poll(ctx)
    addon.types.MIMETIC_PT_photo_pairs.draw(SimpleNamespace(layout=layout), ctx)
    rows = [c[1] for c in layout.calls if c[0] == "label" and c[1][:1].isdigit()]
    last = doc["photos"][2]["file"]
    assert len(rows) == len(picked[last]) and rows[0].startswith("1. ") and all(" px" in r for r in rows)
    layout = Layout()
    addon.types.MIMETIC_PT_photo_texture.draw(SimpleNamespace(layout=layout), ctx)
    assert sum(1 for c in layout.calls if c[0] == "label" and "px RMS" in c[1]) == 3
    # Exported, the pairs are a pairs file; imported into the head again, they are what was picked.
    out = s["tmp"] / "photos" / "picked.json"
    assert export_pairs(skin, str(out)) == sum(len(v) for v in picked.values())
    exported = json.loads(out.read_text())
    got = {e["file"]: {p["landmark"]: p["px"] for p in e["pairs"]} for e in exported["photos"]}
    assert {k: set(v) for k, v in got.items()} == {k: set(v) for k, v in picked.items()}
    for k, v in got.items():
        for n, px in v.items():
            assert np.allclose(px, picked[k][n], atol=1e-3), (k, n)     # stored as float32
    for entry in skin.mimetic.photos:
        entry.pairs.clear()
    assert import_pairs(skin, str(out)) == sum(len(v) for v in picked.values())
    with pytest.raises(MimeticError, match="pairs on head-frame points cannot be stored"):
        import_pairs(skin, str(s["points"]))
