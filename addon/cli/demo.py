"""The headless programs behind the CLI (addon.cli), shared by `python -m mimetic …` and `blender -b -c mimetic …`:

- demo: the generic head in a fresh scene with a studio, a two-view preview, its muscles, a sheet of posed
  expressions (poses.png), the .blend, and a report of what each stage cost;
- pose: one head (the generic one or a .blend's) posed by muscle and jaw parameters into a .blend and a preview.
"""

import os
import time

import numpy as np

import bpy


def _ensure_registered():
    """Register the add-on when this process has not (python -m mimetic with the bpy wheel). True if we did."""
    if hasattr(bpy.types.Object, "mimetic"):
        return False
    from ..registration import register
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
    """The head's parts (muscles and their displays are reported apart)."""
    counts = {}
    for obj in sorted(collection.all_objects, key=lambda o: o.name):
        if obj.type == 'MESH' and obj.mimetic.role != "NONE":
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
    from ...core.io import head_cache
    from ..muscle_fit import build_muscles
    from ..scene import head_root_of, write_head
    from . import render

    stages = {}
    t_all = time.perf_counter()
    registered_here = _ensure_registered()
    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene

        t = time.perf_counter()
        head = head_cache.cached_generic_head(target_faces=faces, eye_colour=eye_colour)
        stages["build_head"] = time.perf_counter() - t

        t = time.perf_counter()
        collection = write_head(head, scene=scene)
        stages["write_scene"] = time.perf_counter() - t

        t = time.perf_counter()
        points = render.framing_points(head_root_of(collection))
        camera = render.setup_studio(scene, points, name=head.name)
        stages["studio"] = time.perf_counter() - t

        t = time.perf_counter()
        views = {}
        images = render.render_views(scene, camera, points, timings=views)
        stages["render"] = time.perf_counter() - t

        t = time.perf_counter()
        sheet = render.side_by_side(images.values())
        preview_path = os.path.join(out, "preview.png")
        render.write_png(sheet, preview_path)
        stages["write_preview"] = time.perf_counter() - t

        t = time.perf_counter()
        skin = head_root_of(collection)
        fitted, _, _ = build_muscles(skin)
        stages["build_muscles"] = time.perf_counter() - t

        t = time.perf_counter()
        blend_path = os.path.join(out, "demo.blend")
        bpy.ops.wm.save_as_mainfile(filepath=blend_path, check_existing=False)
        stages["save"] = time.perf_counter() - t

        poses_path = os.path.join(out, "poses.png")
        poses = pose_sheet(skin, scene, camera, poses_path, stages)

        speech_path = os.path.join(out, "speech.png")
        spoken = speech_sheet(skin, scene, camera, speech_path, stages)
        if spoken.get("baked"):
            # Its own file: demo.blend stays the head at rest, which `pose --head` poses (a posed skin with shape
            # keys would show the keys, not the pose).
            t = time.perf_counter()
            spoken["blend"] = os.path.join(out, "speech.blend")
            bpy.ops.wm.save_as_mainfile(filepath=spoken["blend"], check_existing=False, copy=True)
            stages["save_speech"] = time.perf_counter() - t

        background = [render.to_display(c) for c in render.BACKGROUND]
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
            "poses_png": poses_path,
            "speech_png": speech_path if spoken.get("baked") else None,
            "muscles": {m.name: {"kind": m.kind, "fibres": len(m.fibres)} for m in fitted.muscles},
            "poses": poses,
            "speech": spoken,
            "preview": {"size": list(sheet.shape[1::-1]), "view_size": list(render.VIEW_SIZE),
                        "views": list(images), "fill_target": render.FILL,
                        "head_share": {k: head_share(img, background) for k, img in images.items()}},
        }
    finally:
        if registered_here:
            from ..registration import unregister
            unregister()
    return report


# --- poses --------------------------------------------------------------------------------------------------------

POSE_VIEWS = {"front": (0.0, 2.0), "side": (90.0, 2.0)}   # the side from the subject's left
POSE_VIEW_SIZE = (320, 320)
POSE_FILL = 0.78               # of the mouth region at rest: room for the chin when the jaw opens


def _describe(e):
    """A short line of an expression's parameters for its cell: grouped L/R muscles, jaw in degrees."""
    import math

    parts, seen = [], set()
    for name, v in e.muscles.items():
        base = name[:-2] if name.endswith(("_L", "_R")) else name
        if base in seen:
            continue
        seen.add(base)
        short = base.replace("orbicularis_oris_", "oo_").replace("zygomaticus_major", "zyg").replace(
            "levator_labii_superioris", "lls").replace("depressor_labii_inferioris", "dli").replace(
            "buccinator", "bucc").replace(".protrusion", " prot").replace("lip_round", "round").replace(
            "lip_teeth", "on teeth").replace("lip_seal", "seal")
        parts.append(f"{short} {v:g}")
    if e.jaw_rotation:
        parts.append(f"jaw {math.degrees(e.jaw_rotation):.0f} deg")
    return ", ".join(parts) or "rest"


def pose_sheet(skin, scene, camera, path, stages):
    """Render every core.anatomy.expressions pose from the front and the side into a labelled grid at `path` (three
    poses a row); the head is back at rest afterwards. Adds its stage times to `stages`; returns per pose its
    parameters, the static solve's seconds and the render's."""
    from ...core.anatomy.expressions import EXPRESSIONS
    from .. import pose
    from . import render

    points = render.mouth_points(skin)
    out, cells = {}, []
    solve_total = render_total = 0.0
    for e in EXPRESSIONS:
        pose.set_pose(skin, e.muscles, e.jaw_rotation, e.jaw_translation)
        timings = pose.apply_pose(skin)
        t = time.perf_counter()
        images = render.render_views(scene, camera, points, views=POSE_VIEWS, size=POSE_VIEW_SIZE, fill=POSE_FILL)
        render_s = time.perf_counter() - t
        cells.append((e.label, _describe(e), render.side_by_side(images.values())))
        out[e.name] = {"label": e.label, "muscles": dict(e.muscles), "jaw_rotation_rad": e.jaw_rotation,
                       "jaw_translation_m": e.jaw_translation, "solve_s": timings.get("solve_s", 0.0),
                       "build_engine_s": timings.get("build_engine_s", 0.0), "pose_total_s": timings["total_s"],
                       "render_s": render_s}
        solve_total += timings["total_s"]
        render_total += render_s
    pose.reset_pose(skin)
    t = time.perf_counter()
    render.write_png_rgb(render.labelled_grid(cells, columns=3), path)
    stages["pose"] = solve_total
    stages["render_poses"] = render_total
    stages["write_poses"] = time.perf_counter() - t
    return out


class PoseSession:
    """The `pose` command's head. With a .blend, the file is opened first (its muscles' names are the parameters);
    otherwise the parameters are the default set's and the generic head is built only once they are checked.
    A context manager: it registers the add-on when this process has not, and unregisters it at the end."""

    def __init__(self, head_path=None):
        self.head_path = head_path
        self.skin = None
        self.stages = {}
        self._registered_here = False

    def __enter__(self):
        self._registered_here = _ensure_registered()
        if self.head_path is not None:
            from ...core.errors import MimeticError

            t = time.perf_counter()
            try:
                bpy.ops.wm.open_mainfile(filepath=self.head_path)
            except RuntimeError as e:
                raise MimeticError(f"{self.head_path}: Blender cannot open it ({str(e).strip().splitlines()[-1]})") \
                    from None
            skins = sorted((o for o in bpy.data.objects if o.mimetic.role == "SKIN"), key=lambda o: o.name)
            if not skins:
                raise MimeticError(f"{self.head_path}: the file has no Mimetic head (no object with the role Skin)")
            if len(skins) > 1:
                raise MimeticError(f"{self.head_path}: the file has {len(skins)} Mimetic heads "
                                   f"({', '.join(o.name for o in skins)}); pose takes a file with one")
            self.skin = skins[0]
            self.stages["head"] = time.perf_counter() - t
        return self

    def __exit__(self, *exc):
        if self._registered_here:
            from ..registration import unregister
            unregister()
        return False

    def parameter_names(self):
        from ...core.anatomy.muscles import load_muscle_set
        from ..muscles import muscle_objects, read_muscles

        if self.skin is not None and muscle_objects(self.skin):
            return read_muscles(self.skin).parameter_names()
        return load_muscle_set().parameter_names()

    def head(self):
        """The skin of the session's head with its muscles: the generic head is built (into an empty scene) when no
        file was given, and the default muscles are fitted when the head has none."""
        from ..muscle_fit import build_muscles
        from ..muscles import muscle_objects
        from ..scene import head_root_of, write_head

        if self.skin is None:
            from ...core.io import head_cache

            t = time.perf_counter()
            bpy.ops.wm.read_homefile(use_empty=True)
            head = head_cache.cached_generic_head()
            self.skin = head_root_of(write_head(head, scene=bpy.context.scene))
            self.stages["head"] = time.perf_counter() - t
        t = time.perf_counter()
        if not muscle_objects(self.skin):
            build_muscles(self.skin)
        self.stages["muscles"] = time.perf_counter() - t
        return self.skin

    def pose(self, muscles, jaw_rotation, jaw_translation, out, png=None):
        """Pose and write OUT.blend (and the PNG). Returns the report (stages_s, parameters, files)."""
        from .. import pose
        from . import render

        stages = self.stages
        skin = self.head()
        pose.set_pose(skin, muscles, jaw_rotation, jaw_translation)
        timings = pose.apply_pose(skin)
        stages["build_engine"] = timings.get("build_engine_s", 0.0)
        stages["solve"] = timings.get("solve_s", 0.0)
        t = time.perf_counter()
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        stages["save"] = time.perf_counter() - t
        if png is not None:
            # After the save: the studio (camera, light, world) is for the picture, not part of the posed head's file.
            t = time.perf_counter()
            scene = bpy.context.scene
            points = render.framing_points(skin)
            camera = render.setup_studio(scene, points, name=skin.mimetic.head_name or skin.name)
            images = render.render_views(scene, camera, points)
            render.write_png(render.side_by_side(images.values()), png)
            stages["render"] = time.perf_counter() - t
        return {"stages_s": stages, "muscles": muscles, "jaw_rotation_rad": jaw_rotation,
                "jaw_translation_m": jaw_translation, "files": {"blend": out, "png": png}}


# --- speech -------------------------------------------------------------------------------------------------------

DEMO_SENTENCE = "Hello! Mimetic speaks with muscles: a quiet fox jumps over the moon."
SPEECH_VIEWS = {"front": (0.0, 2.0)}
SPEECH_CELLS = 12              # phone centres shown (evenly chosen when the sentence has more)


def speech_sheet(skin, scene, camera, path, stages, text=DEMO_SENTENCE):
    """Bake `text` (espeak-ng) onto the head (compressed, 16 keys) and render the frame at each of up to SPEECH_CELLS
    phone centres, labelled with the phone, into `path`. Without espeak-ng the demo goes on without speech and says
    why. Returns the bake's figures."""
    from ...core.errors import MimeticError
    from ...core.speech.ipa import to_xsampa
    from .. import speech
    from . import render

    t = time.perf_counter()
    try:
        source = speech.load_input(text=text)
    except MimeticError as e:
        return {"baked": False, "why": str(e)}
    with source:
        report = speech.bake_speech(skin, source, mode="compressed", keys=16, start_frame=1, seed=1)
    stages["bake_speech"] = time.perf_counter() - t
    fps = report["fps"]
    segments = [s for s in source.track.segments if s.phone != "sil"]
    pick = np.unique(np.linspace(0, len(segments) - 1, min(SPEECH_CELLS, len(segments))).round().astype(int))
    points = render.mouth_points(skin)
    cells = []
    t = time.perf_counter()
    for k in pick:
        seg = segments[k]
        # (the bake moved the phones later by the rest lead-in: core.speech.performance.rest_padded)
        frame = 1 + int(round((seg.centre + report.get("audio_offset_s", 0.0)) * fps))
        scene.frame_set(frame)
        images = render.render_views(scene, camera, points, views=SPEECH_VIEWS, size=POSE_VIEW_SIZE, fill=POSE_FILL)
        # (the label is espeak-ng's IPA; OpenCV's fonts draw ASCII only, so it is spelled in X-SAMPA)
        cells.append((f"/{seg.phone}/", f"{to_xsampa(seg.label)}  t={seg.centre:.2f} s  f{frame}",
                      render.side_by_side(images.values())))
    scene.frame_set(1)
    stages["render_speech"] = time.perf_counter() - t
    render.write_png_rgb(render.labelled_grid(cells, columns=min(6, len(cells))), path)
    keep = ("frames", "fps", "rms_mm", "max_mm", "keys", "stages_s", "compressed_table", "warnings")
    return {"baked": True, "text": text, "phones": [s.phone for s in source.track.segments],
            **{k: report[k] for k in keep if k in report}}
