"""The sidebar tab "Mimetic": the active head at a glance."""

import bpy

from ..addon.properties import ROLE_ITEMS
from ..addon.scene import head_objects, head_root
from ..core.errors import MimeticError


class MIMETIC_PT_head(bpy.types.Panel):
    bl_idname = "MIMETIC_PT_head"
    bl_label = "Head"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mimetic"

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


CLASSES = (MIMETIC_PT_head,)
