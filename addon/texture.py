"""Photo texture of a head in Blender (issue 13): the bridge between the scene and core.texture.

What is textured is what the artist sees: the head's render mesh when a dense scan is bound to it (addon.cage), else
the skin. Its UV layer is used as it is; a mesh without one gets a new "UVMap" layer (core.geometry.uv_layout). The
atlas becomes an image (packed into the .blend, or saved beside it) on a new Principled material; the material the mesh
had is kept in the file (a fake user) and named in the record, so nothing of the artist's is lost. The cameras are
stored on the skin (RECORD_PROPERTY, JSON) with the photos' paths, so that `rebake_photo_texture` re-bakes onto the
mesh after any edit with no new clicks; one Blender camera per photo (PHOTO_COLLECTION) shows the photo as its
background, to look through and check the registration.

Every step that can fail (reading photos, the pairs, calibrating, baking) runs before anything in the scene changes.
"""

import json
import os
import time

import numpy as np

import bpy

from ..core.errors import MimeticError

RECORD_PROPERTY = "mimetic_photo_texture"
UV_LAYER = "UVMap"


def texture_target(skin):
    """The mesh object the photos go onto: the head's (first) render mesh, else the skin itself."""
    from .cage import render_meshes

    dense = render_meshes(skin)
    return dense[0] if dense else skin


def _mesh_arrays(obj, skin):
    """(vertices (n, 3) float64 in the skin's frame, i.e. the head frame, at rest; faces (m, 3); uv (m, 3, 2) or
    None) of the target object."""
    from .cage import _to_dense, dense_rest
    from .scene import _read_mesh, rest_skin_positions

    v, f, uv = _read_mesh(obj, "photo texture target")
    if obj == skin:
        return rest_skin_positions(skin, v), f, uv
    T = _to_dense(skin, obj)
    local = dense_rest(obj).astype(np.float64)
    head = (np.linalg.inv(T) @ np.column_stack([local, np.ones(len(local))]).T).T[:, :3]
    return head, f, uv


def _photo_files(photos):
    """The photo paths of a folder or a list of files."""
    from ..core.io.photos import list_photos

    if isinstance(photos, (str, os.PathLike)):
        return [str(p) for p in list_photos(photos)]
    return [str(p) for p in photos]


def _new_image(name, atlas_image):
    """A Blender image of an atlas (res, res, 3) float32 sRGB, row 0 at the bottom (Blender's order)."""
    res = atlas_image.shape[0]
    img = bpy.data.images.new(name, res, res, alpha=False)
    try:
        rgba = np.ones((res, res, 4), np.float32)
        rgba[:, :, :3] = atlas_image
        img.pixels.foreach_set(rgba.ravel())
    except BaseException:
        bpy.data.images.remove(img)
        raise
    return img


def _store_image(img, out_dir, pack):
    """Pack the image, or save it as PNG in out_dir (relative to the .blend when it is saved). Returns its path or
    None."""
    if pack or not out_dir:
        img.pack()
        return None
    path = os.path.join(out_dir, bpy.path.clean_name(img.name) + ".png")
    img.filepath_raw = path
    img.file_format = 'PNG'
    img.save()
    return path


def _photo_cameras(skin, cameras, paths):
    """One Blender camera per photo in a collection under the head's, each with its photo as background."""
    from mathutils import Matrix

    from ..core.texture.calibration import blender_camera

    name = f"{skin.mimetic.head_name or skin.name} photos"
    coll = bpy.data.collections.get(name) or bpy.data.collections.new(name)
    if coll.name not in {c.name for c in bpy.context.scene.collection.children_recursive}:
        parent = skin.users_collection[0] if skin.users_collection else bpy.context.scene.collection
        parent.children.link(coll)
    made = []
    for cam, path in zip(cameras, paths):
        b = blender_camera(cam)
        data = bpy.data.cameras.new(f"photo {cam.name}")
        data.lens = b["lens_mm"]
        data.sensor_width = b["sensor_mm"]
        data.sensor_fit = 'AUTO'
        data.shift_x, data.shift_y = b["shift_x"], b["shift_y"]
        photo = bpy.data.images.load(path, check_existing=True)
        bg = data.background_images.new()
        bg.image = photo
        data.show_background_images = True
        old = coll.objects.get(f"photo {cam.name}")
        if old is not None:
            bpy.data.objects.remove(old)
        obj = bpy.data.objects.new(f"photo {cam.name}", data)
        coll.objects.link(obj)
        # The cameras are in the head frame: parented to the skin, they follow the head.
        obj.parent = skin
        obj.matrix_parent_inverse = Matrix.Identity(4)
        obj.matrix_basis = Matrix([list(map(float, row)) for row in b["matrix_world"]])
        obj["mimetic_photo_resolution"] = list(b["resolution"])
        made.append(obj.name)
    return made


def _plain(report):
    """The report as plain JSON values (numpy arrays and numbers converted), for the panel, the CLI and --json."""
    from ..core.io.json_values import jsonable

    return json.loads(json.dumps(report, default=jsonable))


def bake_photo_texture(skin, photos=None, points_path=None, resolution=2048, pack=True, out_dir=None, refine=True):
    """Texture the head of `skin` from photos (a folder, or a list of files) and the pairs file `points_path`
    (core.io.photos), or - points_path None - from the pairs clicked on its photos in the Image Editor
    (addon.photo_pairs); see the module doc. Returns the report (calibration per photo, refinement, the bake, where
    the image went, seconds). Raises MimeticError naming the photo, the pair or the object; the scene is unchanged
    then."""
    from ..core.io.photos import read_photo, read_photo_points
    from ..core.texture.calibration import camera_record
    from ..core.texture.texturing import texture_from_photos
    from .scene import _new_material, read_head

    t0 = time.perf_counter()
    head = read_head(skin)
    target = texture_target(skin)
    V, F, uv = _mesh_arrays(target, skin)
    if points_path is None:
        import tempfile

        from .photo_pairs import pairs_document

        doc, stored = pairs_document(skin)
        with tempfile.TemporaryDirectory() as d:
            points_path = os.path.join(d, "pairs.json")
            with open(points_path, "w") as f:
                json.dump(doc, f)
            points = read_photo_points(points_path, head.landmark_positions())
        points_path = f"the pairs of head '{skin.name}'"
        files = list(stored.values()) if photos is None else _photo_files(photos)
    else:
        if photos is None:
            raise MimeticError(f"{points_path}: give the photos (a folder or files) with a pairs file")
        files = _photo_files(photos)
        points = read_photo_points(points_path, head.landmark_positions())
    by_name = {os.path.basename(p): p for p in files}
    images, infos = {}, {}
    for q in points:
        path = by_name.get(q.file) or (q.file if os.path.isfile(q.file) else None)
        if path is None:
            raise MimeticError(f"{points_path}: photo '{q.file}' is not among the photos "
                               f"({', '.join(sorted(by_name)) or 'none'})")
        images[q.file], infos[q.file] = read_photo(path)
        by_name[q.file] = path
    t_read = time.perf_counter() - t0
    result = texture_from_photos(V, F, uv, images, infos, points, resolution, refine=refine)
    # Everything that can fail has run: now the scene changes.
    t = time.perf_counter()
    name = skin.mimetic.head_name or skin.name
    me = target.data
    made_uv = False
    if uv is None:
        layer = me.uv_layers.new(name=UV_LAYER)
        layer.data.foreach_set("uv", np.asarray(result.uv, np.float32).ravel())
        me.uv_layers.active = layer
        made_uv = True
    img = _new_image(f"{name} photo texture", result.atlas.image)
    image_path = _store_image(img, out_dir, pack)
    mat = _new_material(f"{name} photo skin", "skin", img)
    old = me.materials[0] if len(me.materials) else None
    if old is not None:
        old.use_fake_user = True
        me.materials[0] = mat
    else:
        me.materials.append(mat)
    cameras = _photo_cameras(skin, result.cameras, [by_name[q.file] for q in points])
    record = {"photos": [os.path.abspath(by_name[q.file]) for q in points],
              "cameras": [camera_record(c) for c in result.cameras], "resolution": int(resolution),
              "target": target.name, "image": img.name, "material": mat.name,
              "previous_material": None if old is None else old.name, "uv": "made" if made_uv else "the mesh's"}
    skin[RECORD_PROPERTY] = json.dumps(record)
    return _plain({"texture": result.report, "image": img.name, "image_path": image_path,
                   "packed": image_path is None, "material": mat.name, "previous_material": record["previous_material"],
                   "target": target.name, "uv": record["uv"], "cameras": cameras,
                   "stages_s": {"read_s": t_read, "texture_s": result.report["seconds"],
                                "write_s": time.perf_counter() - t}, "seconds": time.perf_counter() - t0})


def rebake_photo_texture(skin):
    """Bake the stored photos through the stored cameras onto the head's mesh as it is now (after decimation,
    fitting or any edit), into the same image. Returns the bake's report. Raises MimeticError when the head has no
    photo texture, a photo is gone, or the image was removed."""
    from ..core.io.photos import read_photo
    from ..core.texture.calibration import camera_from_record
    from ..core.texture.texturing import rebake
    from .scene import json_property

    t0 = time.perf_counter()
    record = json_property(skin, RECORD_PROPERTY)
    if not record:
        raise MimeticError(f"head '{skin.name}' has no photo texture to re-bake (bake one from photos first)")
    cameras = [camera_from_record(r, f"head '{skin.name}'") for r in record["cameras"]]
    images = []
    for path in record["photos"]:
        if not os.path.isfile(path):
            raise MimeticError(f"head '{skin.name}': its photo {path} is gone; put it back or bake from photos again")
        images.append(read_photo(path)[0])
    target = texture_target(skin)
    V, F, uv = _mesh_arrays(target, skin)
    img = bpy.data.images.get(record["image"])
    if img is None:
        raise MimeticError(f"head '{skin.name}': its photo texture image '{record['image']}' was removed; bake from "
                           f"photos again")
    result = rebake(V, F, uv, images, cameras, int(record["resolution"]))
    me = target.data
    if uv is None:
        layer = me.uv_layers.new(name=UV_LAYER)
        layer.data.foreach_set("uv", np.asarray(result.uv, np.float32).ravel())
        me.uv_layers.active = layer
    res = result.atlas.image.shape[0]
    if tuple(img.size) != (res, res):
        img.scale(res, res)
    rgba = np.ones((res, res, 4), np.float32)
    rgba[:, :, :3] = result.atlas.image
    img.pixels.foreach_set(rgba.ravel())
    if img.packed_file is not None:
        img.pack()
    elif img.filepath_raw:
        img.save()
    return _plain({"texture": result.report, "image": img.name, "target": target.name,
                   "seconds": time.perf_counter() - t0})
