"""Fit Skull, Refit Skull, Apply Skull Transform (paper §4.3): thin shells over addon.skull_fit. All undoable; a bad
landmark set is reported and leaves the scene as it was."""

from bpy.props import BoolProperty, EnumProperty, StringProperty

from .base import MimeticOperator

UNIT_ITEMS = (("auto", "Auto", "From the head's size (a head is about 230 mm chin to crown)"),
              ("mm", "Millimetres", ""), ("cm", "Centimetres", ""), ("m", "Metres", ""))


def _summary(record):
    worst = max(record["per_landmark_mm"].items(), key=lambda kv: kv[1], default=("-", 0.0))
    return (f"{len(record['per_landmark_mm'])} landmarks, residual RMS {record['rms_mm']:.2f} mm, max "
            f"{record['max_mm']:.2f} mm ({worst[0]})")


class MIMETIC_OT_fit_skull(MimeticOperator):
    """Fit the generic skull, jaw, eyes, teeth and tongue to the active scan by its landmarks: a new head over the
    scan (the scan itself is not changed). On a head, refit its skull from its landmarks"""

    bl_idname = "mimetic.fit_skull"
    bl_label = "Fit Skull"
    bl_options = {'REGISTER', 'UNDO'}

    landmarks_path: StringProperty(name="Landmarks", subtype='FILE_PATH',
                                   description="Landmark JSON (positions in the object's local coordinates); empty: "
                                               "the landmarks stored on the object")
    units: EnumProperty(name="Units", items=UNIT_ITEMS, default="auto",
                        description="The scan's length unit (Blender units as imported)")
    hide_scan: BoolProperty(name="Hide Scan", default=False, description="Hide the scan object after the fit")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == 'MESH'

    def run(self, context):
        import bpy

        from ..addon import skull_fit
        from ..addon.scene import head_root

        obj = context.active_object
        skin = head_root(obj)
        if skin is not None:
            record = skull_fit.refit_skull(skin)
            self.report({'INFO'}, f"'{skin.name}' refitted: {_summary(record)}")
            return None
        path = bpy.path.abspath(self.landmarks_path) if self.landmarks_path else None
        skin, record, _ = skull_fit.fit_skull_on_scan(context, obj, path, self.units)
        if self.hide_scan:
            obj.hide_set(True)
        for o in list(context.view_layer.objects.selected):
            o.select_set(False)
        skin.select_set(True)
        context.view_layer.objects.active = skin
        self.report({'INFO'}, f"'{obj.name}' -> '{skin.name}': {_summary(record)}")
        return None


class _HeadOperator(MimeticOperator):
    @classmethod
    def poll(cls, context):
        from ..addon.scene import head_root

        return head_root(context.active_object) is not None


class MIMETIC_OT_refit_skull(_HeadOperator):
    """Fit the active head's skull again from its landmarks (after picking or moving some); the skull's hand-made
    transform is replaced by the fit"""

    bl_idname = "mimetic.refit_skull"
    bl_label = "Refit Skull"
    bl_options = {'REGISTER', 'UNDO'}

    rebuild_muscles: BoolProperty(
        name="Rebuild Muscles", default=True,
        description="Adapt the head's muscles to the new skull and link the skin to them again (paper §4.3); "
                    "hand edits of the muscles are replaced. Off: the muscles stay as they are")

    def run(self, context):
        from ..addon import skull_fit
        from ..addon.muscles import muscle_objects
        from ..addon.scene import active_head

        skin = active_head(context)
        record = skull_fit.refit_skull(skin)
        rebuilt = ""
        if self.rebuild_muscles and muscle_objects(skin):
            from ..addon.muscle_fit import build_muscles
            _, curves, _ = build_muscles(skin)
            rebuilt = f"; {len(curves)} muscles adapted"
        self.report({'INFO'}, f"'{skin.name}' refitted: {_summary(record)}{rebuilt}")


class MIMETIC_OT_apply_skull_transform(_HeadOperator):
    """Keep the skull where you moved, rotated or scaled it: the cranium's transform becomes the head's skull
    placement, jaw, teeth, tongue and eyes following"""

    bl_idname = "mimetic.apply_skull_transform"
    bl_label = "Apply Skull Transform"
    bl_options = {'REGISTER', 'UNDO'}

    def run(self, context):
        from ..addon import skull_fit
        from ..addon.scene import active_head

        skin = active_head(context)
        record = skull_fit.apply_skull_transform(skin)
        self.report({'INFO'}, f"'{skin.name}': skull placed by hand" + (f"; {_summary(record)}" if record else ""))


CLASSES = (MIMETIC_OT_fit_skull, MIMETIC_OT_refit_skull, MIMETIC_OT_apply_skull_transform)
