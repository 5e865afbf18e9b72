"""The demo: the generic head in a fresh scene with a studio, a two-view preview, the .blend, and a report of what it
cost. Shared by `python -m mimetic demo` and `blender -b -c mimetic demo` (addon.cli)."""

import os
import time

import numpy as np

import bpy


def _ensure_registered():
    """Register the add-on when this process has not (python -m mimetic with the bpy wheel). True if we did."""
    if hasattr(bpy.types.Object, "mimetic"):
        return False
    from .. import register
    register()
    return True


def _build_timings(head):
    """Sub-stage seconds the head builder recorded, if it exposes them (Head.timings or builder attributes)."""
    for source in (getattr(head, "timings", None), getattr(head, "attributes", {}).get("timings")
                   if isinstance(getattr(head, "attributes", None), dict) else None):
        if isinstance(source, dict) and source:
            return {str(k): float(v) for k, v in source.items() if isinstance(v, (int, float))}
    return None


def _object_counts(collection):
    counts = {}
    for obj in sorted(collection.all_objects, key=lambda o: o.name):
        if obj.type == 'MESH':
            counts[obj.name] = {"role": obj.mimetic.role, "vertices": len(obj.data.vertices),
                                "triangles": sum(len(p.vertices) - 2 for p in obj.data.polygons)}
    return counts


def head_share(image, background):
    """Share of pixels (0..1) of an (H, W, 4) image whose colour differs from the background colour."""
    diff = np.abs(image[..., :3] - np.asarray(background)[None, None, :3]).max(axis=2)
    return float((diff > 4 / 255).mean())


def demo(out, faces=3600, eye_colour="brown"):
    """Build, stage, render and save into folder `out` (exists, writable). Returns the report (a JSON-able dict);
    the caller writes it. Raises MimeticError for what the user can fix (e.g. faces out of range)."""
    from ..core import generic_head
    from . import preview
    from .scene import head_root_of, write_head

    stages = {}
    t_all = time.perf_counter()
    registered_here = _ensure_registered()
    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene

        t = time.perf_counter()
        head = generic_head.build_generic_head(target_faces=faces, eye_colour=eye_colour)
        stages["build_head"] = time.perf_counter() - t

        t = time.perf_counter()
        collection = write_head(head, scene=scene)
        stages["write_scene"] = time.perf_counter() - t

        t = time.perf_counter()
        points = preview.framing_points(head_root_of(collection))
        camera = preview.setup_studio(scene, points, name=head.name)
        stages["studio"] = time.perf_counter() - t

        t = time.perf_counter()
        views = {}
        images = preview.render_views(scene, camera, points, timings=views)
        stages["render"] = time.perf_counter() - t

        t = time.perf_counter()
        sheet = preview.side_by_side(images.values())
        preview_path = os.path.join(out, "preview.png")
        preview.write_png(sheet, preview_path)
        stages["write_preview"] = time.perf_counter() - t

        t = time.perf_counter()
        blend_path = os.path.join(out, "demo.blend")
        bpy.ops.wm.save_as_mainfile(filepath=blend_path, check_existing=False)
        stages["save"] = time.perf_counter() - t

        background = [preview.to_display(c) for c in preview.BACKGROUND]
        report = {
            "blender_version": bpy.app.version_string,
            "head": head.name,
            "faces_requested": faces,
            "eye_colour": eye_colour,
            "stages_s": stages,
            "build_head_stages_s": _build_timings(head),
            "render_views_s": views,
            "total_s": time.perf_counter() - t_all,
            "objects": _object_counts(collection),
            "files": {"blend": blend_path, "preview": preview_path},
            "preview": {"size": list(sheet.shape[1::-1]), "view_size": list(preview.VIEW_SIZE),
                        "views": list(images), "fill_target": preview.FILL,
                        "head_share": {k: head_share(img, background) for k, img in images.items()}},
        }
    finally:
        if registered_here:
            from .. import unregister
            unregister()
    return report
