"""The sidebar tab "Mimetic": the active head at a glance, its muscles and pose, the muscle editor, and the scan
steps for a mesh that is not a head yet."""

import json

import bpy

from ..addon.properties import ROLE_ITEMS
from ..addon.scene import head_objects, head_root
from ..core.errors import MimeticError


class _Sidebar:
    """Where every Mimetic panel lives: the 3D View's sidebar, tab "Mimetic"."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mimetic"


class _HeadPanel(_Sidebar):
    """A sidebar panel shown while a Mimetic head (or a part of it) is active."""

    @classmethod
    def poll(cls, context):
        return head_root(context.active_object) is not None


class MIMETIC_PT_head(_Sidebar, bpy.types.Panel):
    bl_idname = "MIMETIC_PT_head"
    bl_label = "Head"

    def draw(self, context):
        layout = self.layout
        skin = head_root(context.active_object)
        if skin is None:
            layout.label(text="No Mimetic head is active", icon='INFO')
            layout.operator("mimetic.add_head", icon='USER')
            return
        p = skin.mimetic
        col = layout.column(align=True)
        col.label(text=p.head_name or skin.name, icon='USER')
        mesh = skin.data
        col.label(text=f"Skin: {len(mesh.vertices)} vertices, {len(mesh.polygons)} triangles")
        try:
            objects = head_objects(skin)
        except MimeticError as e:  # a broken head must not break the sidebar; say what is wrong instead
            col.label(text=str(e), icon='ERROR')
            return
        missing = sorted(r for r in p.parts if r not in objects)
        col.label(text=f"Parts: {len(objects) - 1} of {len(p.parts)}")
        if missing:
            label = {ident: name for ident, name, _ in ROLE_ITEMS}
            col.label(text="Missing: " + ", ".join(label[r] for r in missing), icon='ERROR')
        col.label(text=f"Landmarks: {len(p.landmarks)} skin, {len(p.bone_landmarks)} bone")
        layout.label(text=f"Eye colour: {p.eye_colour.capitalize()}")
        from ..addon.cage import render_meshes

        dense = render_meshes(skin)
        col = layout.column(align=True)
        col.label(text=f"Render meshes: {', '.join(o.name for o in dense) or 'none (the skin is shown)'}",
                  icon='MOD_MESHDEFORM')
        row = col.row(align=True)
        row.operator("mimetic.bind_render_mesh")
        row.operator("mimetic.unbind_render_mesh")


def _label(name):
    """zygomaticus_major_L -> Zygomaticus Major L (the parameter name stays in the tooltip's Python path)."""
    return name.replace("_", " ").title()


class MIMETIC_PT_muscles(_HeadPanel, bpy.types.Panel):
    """The head's muscles and jaw as pose sliders (paper §5.1 parameters), and the buttons that build and pose."""

    bl_idname = "MIMETIC_PT_muscles"
    bl_label = "Muscles"

    def draw(self, context):
        from ..addon.muscles import muscle_objects

        layout = self.layout
        skin = head_root(context.active_object)
        p = skin.mimetic
        muscles = muscle_objects(skin)
        layout.operator("mimetic.build_muscles", text="Rebuild Muscles" if muscles else "Build Muscles",
                        icon='FORCE_LENNARDJONES')
        if not muscles:
            layout.label(text="No muscles yet", icon='INFO')
            return
        col = layout.column(align=True)
        col.label(text="Jaw")
        col.prop(p, "jaw_rotation", text="Opening", slider=True)
        col.prop(p, "jaw_translation", text="Forward", slider=True)
        col = layout.column(align=True)
        col.label(text="Lips")
        col.prop(p, "lip_seal", text="Seal", slider=True)
        col.prop(p, "lip_round", text="Rounding", slider=True)
        col.prop(p, "lip_teeth", text="On Teeth", slider=True)
        col = layout.column(align=True)
        col.label(text="Contraction")
        for obj in muscles:
            col.prop(obj.mimetic.muscle, "contraction", text=_label(obj.mimetic.muscle.name), slider=True)
        sphincters = [o for o in muscles if o.mimetic.muscle.kind == "sphincter"]
        if sphincters:
            col = layout.column(align=True)
            col.label(text="Protrusion")
            for obj in sphincters:
                col.prop(obj.mimetic.muscle, "protrusion", text=_label(obj.mimetic.muscle.name), slider=True)
        row = layout.row(align=True)
        row.prop(p, "auto_pose", text="Auto")
        row.operator("mimetic.pose_head", icon='PLAY')
        row.operator("mimetic.reset_pose", icon='LOOP_BACK')
        op = layout.operator("mimetic.live_preview", text="Live Preview", icon='PLAY_SOUND')
        op.source = "sliders"
        if p.pose_error:
            layout.label(text=p.pose_error, icon='ERROR')
        layout.prop(skin, "display_type", text="Skin")


class MIMETIC_PT_muscle_editor(_Sidebar, bpy.types.Panel):
    """The active muscle: its type and parameters, its fibres, mirroring onto its twin."""

    bl_idname = "MIMETIC_PT_muscle_editor"
    bl_label = "Muscle Editor"

    @classmethod
    def poll(cls, context):
        from ..addon.muscles import is_muscle

        return is_muscle(context.active_object)

    def draw(self, context):
        from ..addon.muscles import active_fibre, twin_name

        layout = self.layout
        obj = context.active_object
        m = obj.mimetic.muscle
        layout.label(text=_label(m.name), icon='FORCE_LENNARDJONES')
        layout.prop(m, "kind")
        col = layout.column(align=True)
        col.prop(m, "width")
        col.prop(m, "thickness")
        col.prop(m, "depth")
        col.prop(m, "max_contraction", slider=True)
        layout.prop(m, "follows")
        if m.kind == "linear":
            layout.prop(m, "origin_bone")
        else:
            col = layout.column(align=True)
            col.prop(m, "axis_origin")
            col.prop(m, "axis_direction")
            col.prop(m, "max_protrusion")
            col.prop(m, "protrusion_gradient")
        splines = obj.data.splines
        active = active_fibre(obj)
        layout.label(text=f"Fibres: {len(splines)}" + (f" (active: {active})" if active is not None else ""),
                     icon='CURVE_PATH')
        row = layout.row(align=True)
        row.operator("object.editmode_toggle", text="Edit Fibres" if obj.mode != 'EDIT' else "Done",
                     icon='EDITMODE_HLT')
        row = layout.row(align=True)
        row.operator("mimetic.add_fibre", icon='ADD')
        row.operator("mimetic.delete_fibre", icon='REMOVE')
        twin = twin_name(m.name)
        if twin:
            layout.operator("mimetic.mirror_muscle", text=f"Mirror onto {_label(twin)}", icon='MOD_MIRROR')


class MIMETIC_PT_speech(_HeadPanel, bpy.types.Panel):
    """Bake Speech: the line (a phone file and its audio, text, or a recording and its transcript), the bake mode,
    and the last bake's figures."""

    bl_idname = "MIMETIC_PT_speech"
    bl_label = "Speech"

    def draw(self, context):

        layout = self.layout
        skin = head_root(context.active_object)
        s = skin.mimetic.speech
        layout.prop(s, "source", expand=True)
        if s.source == "TEXT":
            layout.prop(s, "text", text="")
            layout.prop(s, "voice")
        elif s.source == "AUDIO":
            layout.prop(s, "audio")
            layout.prop(s, "transcript")
        else:
            layout.prop(s, "phonemes")
            layout.prop(s, "audio")
        col = layout.column(align=True)
        col.prop(s, "mode")
        if s.mode == "compressed":
            col.prop(s, "keys")
        col.prop(s, "start_frame")
        row = layout.row(align=True)
        row.prop(s, "blink", toggle=True)
        row.prop(s, "head_motion", toggle=True)
        row.prop(s, "visemes", toggle=True)
        if s.blink or s.head_motion:
            layout.prop(s, "seed")
        row = layout.row(align=True)
        row.prop(s, "frame_range", toggle=True)
        if s.source != "TEXT" and s.audio:
            row.prop(s, "pack_audio", toggle=True)
        row = layout.row(align=True)
        row.operator("mimetic.bake_speech", icon='SPEAKER')
        op = row.operator("mimetic.live_preview", text="Preview", icon='PLAY')
        op.source, op.blink, op.head_motion = "line", s.blink, s.head_motion
        row.operator("mimetic.remove_speech", text="", icon='TRASH')
        if s.report:
            try:
                r = json.loads(s.report)
            except ValueError:
                return
            col = layout.column(align=True)
            col.label(text=f"{r['frames']} frames, {r['keys_written']} keys ({r['mode']})", icon='INFO')
            if r["mode"] != "exact":
                col.label(text=f"Error: {r['rms_mm']:.3f} mm RMS, {r['max_mm']:.3f} mm max")


class MIMETIC_PT_eyes(_HeadPanel, bpy.types.Panel):
    """Eyes (addon.eyes): the gaze target, saccades, lids following the gaze, the pupil; what the last aim said."""

    bl_idname = "MIMETIC_PT_eyes"
    bl_label = "Eyes"
    bl_parent_id = "MIMETIC_PT_head"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        e = head_root(context.active_object).mimetic.eyes
        row = layout.row(align=True)
        row.prop(e, "gaze_target", text="Target")
        row.operator("mimetic.add_gaze_target", text="", icon='ADD')
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(e, "saccades", toggle=True)
        row.prop(e, "lids_follow", toggle=True)
        if e.saccades:
            col.prop(e, "saccade_seed")
        layout.prop(e, "pupil_mm")
        layout.operator("mimetic.aim_eyes", icon='HIDE_OFF')
        if e.note:
            layout.label(text=e.note, icon='INFO')


class MIMETIC_PT_scan(_Sidebar, bpy.types.Panel):
    """A mesh that is not (yet) a Mimetic head: the scan steps, and the figures of the step that made it."""

    bl_idname = "MIMETIC_PT_scan"
    bl_label = "Scan"

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == 'MESH' and (head_root(obj) is None or bool(obj.mimetic.scan_report))

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        col = layout.column(align=True)
        if head_root(obj) is None:
            col.label(text=f"{obj.name}: {len(obj.data.vertices)} vertices, {len(obj.data.polygons)} faces",
                      icon='MESH_DATA')
            col.operator("mimetic.clean_scan", icon='BRUSH_DATA')
            col.operator("mimetic.decimate_scan", icon='MOD_DECIM')
            col.operator("mimetic.make_head_from_scan", icon='USER')
        if obj.mimetic.scan_report:
            try:
                r = json.loads(obj.mimetic.scan_report)
            except ValueError:
                return
            box = layout.box().column(align=True)
            for name, step in r.get("steps", {}).items():
                b, a = step["before"], step["after"]
                box.label(text=f"{name.title()}: {b['triangles']} → {a['triangles']} triangles, "
                               f"{step['seconds']:.2f} s")
                if "max_error_mm" in step:
                    box.label(text=f"  error {step['max_error_mm']:.2f} mm max, {step['rms_error_mm']:.2f} mm RMS")
                if "min_angle_p5_deg" in step:
                    box.label(text=f"  min angle (5th pct.) {step['min_angle_p5_deg']:.1f}°, longest edge "
                                   f"{step['longest_over_mean_edge']:.1f}× mean")


class MIMETIC_PT_landmarks(_Sidebar, bpy.types.Panel):
    """Landmarks of the active mesh (a scan or a head's skin): which are set, the one asked for next, pick, redo,
    clear, mirror, import and export; then Fit Skull, and on a head the skull's residual per landmark as it stands
    now (moved by hand or fitted), Refit and Apply Skull Transform."""

    bl_idname = "MIMETIC_PT_landmarks"
    bl_label = "Landmarks and Skull"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == 'MESH'

    def draw(self, context):
        from ..addon.landmarks import PICK_PROPERTY
        from ..addon.skull_fit import live_residuals
        from ..core.fitting.landmarks import PICK_ORDER

        layout = self.layout
        obj = context.active_object
        skin = head_root(obj)
        target = skin if skin is not None else obj
        stored = target.mimetic.landmarks
        current = target.get(PICK_PROPERTY, "")
        try:
            measured = live_residuals(skin) if skin is not None else None
        except MimeticError as e:  # a broken head must not break the sidebar
            layout.label(text=str(e), icon='ERROR')
            measured = None
        per = measured["per_landmark_mm"] if measured else {}
        layout.label(text=f"{target.name}: {sum(k in stored for k in PICK_ORDER)} of {len(PICK_ORDER)} set",
                     icon='EMPTY_SINGLE_ARROW')
        layout.operator("mimetic.pick_landmarks", icon='RESTRICT_SELECT_OFF')
        col = layout.column(align=True)
        for name in PICK_ORDER:
            row = col.row(align=True)
            is_set = name in stored
            icon = 'RADIOBUT_ON' if name == current else ('CHECKMARK' if is_set else 'RADIOBUT_OFF')
            text = name + (f"  {per[name]:.1f} mm" if name in per else "")
            row.operator("mimetic.select_landmark", text=text, icon=icon, emboss=name == current).name = name
            if is_set:
                row.operator("mimetic.clear_landmark", text="", icon='X').name = name
        row = layout.row(align=True)
        row.operator("mimetic.mirror_landmarks", text="Mirror L → R").side = 'L'
        row.operator("mimetic.mirror_landmarks", text="Mirror R → L").side = 'R'
        row = layout.row(align=True)
        row.operator("mimetic.import_landmarks", icon='IMPORT')
        row.operator("mimetic.export_landmarks", icon='EXPORT')
        layout.separator()
        if skin is None:
            layout.operator("mimetic.fit_skull", icon='BONE_DATA')
            return
        if measured:
            layout.label(text=f"Skull residual: {measured['rms_mm']:.2f} mm RMS, {measured['max_mm']:.2f} mm max")
        row = layout.row(align=True)
        row.operator("mimetic.refit_skull", icon='FILE_REFRESH')
        row.operator("mimetic.apply_skull_transform", icon='OBJECT_ORIGIN')


class MIMETIC_PT_photo_texture(_HeadPanel, bpy.types.Panel):
    """Photo Texture: bake the head's skin from photos and point pairs; the stored cameras and their click errors."""

    bl_idname = "MIMETIC_PT_photo_texture"
    bl_label = "Photo Texture"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        from ..addon.scene import json_property
        from ..addon.texture import RECORD_PROPERTY

        layout = self.layout
        skin = head_root(context.active_object)
        record = json_property(skin, RECORD_PROPERTY)
        row = layout.row(align=True)
        row.operator("mimetic.bake_photo_texture", icon='IMAGE_DATA')
        if record:
            row.operator("mimetic.rebake_photo_texture", text="", icon='FILE_REFRESH')
            col = layout.column(align=True)
            col.label(text=f"{record['image']} ({record['resolution']} px) on '{record['target']}'", icon='INFO')
            for cam in record["cameras"]:
                col.label(text=f"{cam['name']}: {sum(cam['inliers'])}/{len(cam['inliers'])} pairs, "
                               f"{cam['rms_px']:.2f} px RMS")


def _pair_residuals(skin, image, count):
    """Each stored pair's (residual px, inlier) from the head's last photo bake, when it was baked from these pairs
    (the camera of this photo's file, with as many pairs); else None."""
    import os

    from ..addon.scene import json_property
    from ..addon.texture import RECORD_PROPERTY

    record = json_property(skin, RECORD_PROPERTY)
    name = os.path.basename(bpy.path.abspath(image.filepath)) if image.filepath else image.name
    for cam in (record or {}).get("cameras", []):
        if cam.get("name") == name and len(cam.get("residuals_px", [])) == count:
            return list(zip(cam["residuals_px"], cam["inliers"]))
    return None


class MIMETIC_PT_photo_pairs(bpy.types.Panel):
    """Image Editor sidebar, tab Mimetic: the pairs clicked on the photo shown, for the active head - numbered,
    each with its pixel, to redo or delete; the pick tool; export and import."""

    bl_space_type = 'IMAGE_EDITOR'
    bl_region_type = 'UI'
    bl_category = "Mimetic"
    bl_idname = "MIMETIC_PT_photo_pairs"
    bl_label = "Photo Pairs"

    @classmethod
    def poll(cls, context):
        return head_root(context.active_object) is not None

    def draw(self, context):
        from ..addon.photo_pairs import photo_entry

        layout = self.layout
        skin = head_root(context.active_object)
        image = getattr(context.space_data, "image", None)
        layout.label(text=f"Head: {skin.name}", icon='USER')
        if image is None:
            layout.label(text="Open a photo of the head here", icon='INFO')
        else:
            entry = photo_entry(skin, image, create=False)
            layout.operator("mimetic.pick_photo_pairs", icon='RESTRICT_SELECT_OFF')
            if entry is not None:
                if entry.asked:
                    layout.label(text=f"Next: {entry.asked}")
                layout.prop(entry, "focal_35mm")
                residuals = _pair_residuals(skin, image, len(entry.pairs))
                col = layout.column(align=True)
                for i, pair in enumerate(entry.pairs):
                    row = col.row(align=True)
                    fit = "" if residuals is None else (f"  {residuals[i][0]:.1f} px" +
                                                        ("" if residuals[i][1] else " (rejected)"))
                    row.label(text=f"{i + 1}. {pair.name}  ({pair.px[0]:.0f}, {pair.px[1]:.0f}){fit}",
                              icon='NONE' if residuals is None or residuals[i][1] else 'ERROR')
                    row.operator("mimetic.select_photo_pair", text="", icon='FILE_REFRESH').name = pair.name
                    row.operator("mimetic.remove_photo_pair", text="", icon='X').name = pair.name
        row = layout.row(align=True)
        row.operator("mimetic.import_photo_pairs", icon='IMPORT')
        row.operator("mimetic.export_photo_pairs", icon='EXPORT')


CLASSES = (MIMETIC_PT_head, MIMETIC_PT_eyes, MIMETIC_PT_scan, MIMETIC_PT_landmarks, MIMETIC_PT_muscles,
           MIMETIC_PT_muscle_editor,
           MIMETIC_PT_speech, MIMETIC_PT_photo_texture, MIMETIC_PT_photo_pairs)
