"""Landmarks on the active mesh: pick them in the viewport, redo or clear one, mirror a side, import and export
JSON (addon.landmarks holds the logic; these are thin shells). Every operator is undoable and changes only the
active object's landmarks."""

import bpy
from bpy.props import EnumProperty, FloatVectorProperty, StringProperty

from .base import ClickPickLoop, MimeticOperator


def _active_mesh(context):
    obj = context.active_object
    return obj is not None and obj.type == 'MESH'


class _LandmarkOperator(MimeticOperator):
    @classmethod
    def poll(cls, context):
        return _active_mesh(context)


class MIMETIC_OT_pick_landmarks(ClickPickLoop, _LandmarkOperator):
    """Click landmarks on the active mesh: the panel's current name goes where you click, then the next unset
    one is asked for. Right click or Esc ends; the mouse wheel and middle button still move the view"""

    bl_idname = "mimetic.pick_landmarks"
    bl_label = "Pick Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    # The execute path (scripts, background Blender): one ray, world space.
    origin: FloatVectorProperty(name="Ray Origin", size=3, subtype='TRANSLATION',
                                description="World-space start of the ray (one pick without the viewport)")
    direction: FloatVectorProperty(name="Ray Direction", size=3, default=(0.0, 1.0, 0.0), subtype='DIRECTION',
                                   description="World-space direction of the ray")

    def run(self, context):
        from ..addon.landmarks import LandmarkPicker

        picker = LandmarkPicker(context.active_object)
        asked = picker.current
        hit = picker.pick(self.origin, self.direction)
        if hit is None:
            self.report({'WARNING'}, "every landmark is set" if asked is None else
                        f"the ray missed '{context.active_object.name}'; '{asked}' is not set")
            return {'CANCELLED'}
        self.report({'INFO'}, f"'{hit[0]}' set; next: {picker.current or 'none (all set)'}")
        return None

    def invoke(self, context, event):
        from ..addon.landmarks import LandmarkPicker
        from ..core.errors import MimeticError

        area = context.area
        region = None if area is None or area.type != 'VIEW_3D' else \
            next((r for r in area.regions if r.type == 'WINDOW'), None)
        if region is None:
            self.report({'ERROR'}, "Pick Landmarks works in a 3D Viewport")
            return {'CANCELLED'}
        try:
            self._picker = LandmarkPicker(context.active_object)
        except MimeticError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        # Invoked from the sidebar, context.region is the sidebar: rays come from the viewport's own region.
        self._area, self._region, self._rv3d = area, region, area.spaces.active.region_3d
        self._header()
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _header(self):
        name = self._picker.current
        self._area.header_text_set(f"Pick landmark: {name} — click on the surface; right click or Esc ends"
                                   if name else "All landmarks set — right click or Esc ends")

    def _click(self, x, y):
        from bpy_extras import view3d_utils

        origin = view3d_utils.region_2d_to_origin_3d(self._region, self._rv3d, (x, y))
        direction = view3d_utils.region_2d_to_vector_3d(self._region, self._rv3d, (x, y))
        if self._picker.pick(origin, direction) is None:
            self.report({'WARNING'}, "missed the surface")


class MIMETIC_OT_select_landmark(_LandmarkOperator):
    """Make this landmark the one the next pick sets (to redo it)"""

    bl_idname = "mimetic.select_landmark"
    bl_label = "Pick This Landmark Next"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Landmark")

    def run(self, context):
        from ..addon.landmarks import LandmarkPicker

        LandmarkPicker(context.active_object).select(self.name)


class MIMETIC_OT_clear_landmark(_LandmarkOperator):
    """Remove this landmark from the active mesh"""

    bl_idname = "mimetic.clear_landmark"
    bl_label = "Clear Landmark"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Landmark")

    def run(self, context):
        from ..addon.landmarks import clear_landmark

        if not clear_landmark(context.active_object, self.name):
            self.report({'WARNING'}, f"'{self.name}' was not set")
            return {'CANCELLED'}
        return None


class MIMETIC_OT_mirror_landmarks(_LandmarkOperator):
    """Copy one side's landmarks to the other, reflected across the head's midline and put on the surface"""

    bl_idname = "mimetic.mirror_landmarks"
    bl_label = "Mirror Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    side: EnumProperty(name="From", items=(("L", "Left to Right", "Copy the _L landmarks to _R"),
                                           ("R", "Right to Left", "Copy the _R landmarks to _L")), default="L")

    def run(self, context):
        from ..addon.landmarks import LandmarkPicker

        names = LandmarkPicker(context.active_object).mirror(self.side)
        self.report({'INFO'}, f"mirrored: {', '.join(names)}")


class MIMETIC_OT_import_landmarks(_LandmarkOperator):
    """Read landmarks from a JSON file (the fixture format, positions in the object's local coordinates) onto the
    active mesh; a bad file changes nothing"""

    bl_idname = "mimetic.import_landmarks"
    bl_label = "Import Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File", subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        from ..addon.landmarks import import_landmarks

        names, _ = import_landmarks(context.active_object, bpy.path.abspath(self.filepath))
        self.report({'INFO'}, f"{len(names)} landmarks read onto '{context.active_object.name}'")


class MIMETIC_OT_export_landmarks(_LandmarkOperator):
    """Write the active mesh's landmarks to a JSON file (the fixture format, positions in its local coordinates)"""

    bl_idname = "mimetic.export_landmarks"
    bl_label = "Export Landmarks"
    bl_options = {'REGISTER'}

    filepath: StringProperty(name="File", subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = f"{context.active_object.name}_landmarks.json"
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        from ..addon.landmarks import export_landmarks

        names = export_landmarks(context.active_object, bpy.path.abspath(self.filepath))
        self.report({'INFO'}, f"{len(names)} landmarks written to {self.filepath}")


CLASSES = (MIMETIC_OT_pick_landmarks, MIMETIC_OT_select_landmark, MIMETIC_OT_clear_landmark,
           MIMETIC_OT_mirror_landmarks, MIMETIC_OT_import_landmarks, MIMETIC_OT_export_landmarks)
