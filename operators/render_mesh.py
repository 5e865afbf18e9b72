"""Bind Render Mesh / Unbind Render Mesh: a dense mesh (the full scan, a sculpt) driven by a head's skin as its
simulation cage (addon.cage). Undoable; the dense mesh's own data is only given the binding's attributes."""

from .base import MimeticOperator


def _head_and_dense(context):
    from ..addon.scene import head_root
    from ..core.errors import MimeticError

    dense = context.active_object
    heads = {head_root(o) for o in context.selected_objects if o is not dense} - {None}
    if dense is None or dense.type != 'MESH':
        raise MimeticError("make the dense mesh active (and select the head too)")
    if len(heads) != 1:
        raise MimeticError(f"select exactly one Mimetic head beside the active mesh '{dense.name}' "
                           f"({len(heads)} selected)")
    return heads.pop(), dense


class MIMETIC_OT_bind_render_mesh(MimeticOperator):
    """Bind the active mesh to the selected head: its skin becomes the mesh's simulation cage, and every pose,
    Live Preview frame and speech bake of the head moves the mesh too"""

    bl_idname = "mimetic.bind_render_mesh"
    bl_label = "Bind Render Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == 'MESH' and len(context.selected_objects) >= 2

    def run(self, context):
        from ..addon.cage import bind_render_mesh

        skin, dense = _head_and_dense(context)
        r = bind_render_mesh(skin, dense)
        self.report({'INFO'}, f"'{dense.name}' bound to '{skin.name}': {r['vertices']} vertices on "
                              f"{r['cage_triangles']} cage triangles, rest error {r['rest_max_mm']:.4f} mm, "
                              f"{r['seconds']:.2f} s")


class MIMETIC_OT_unbind_render_mesh(MimeticOperator):
    """Unbind the active render mesh from its head (its rest shape comes back; the head shows its skin again)"""

    bl_idname = "mimetic.unbind_render_mesh"
    bl_label = "Unbind Render Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        from ..addon.cage import CAGE_PROPERTY

        obj = context.active_object
        return obj is not None and obj.get(CAGE_PROPERTY) is not None

    def run(self, context):
        from ..addon.cage import unbind_render_mesh

        unbind_render_mesh(context.active_object)
        self.report({'INFO'}, f"'{context.active_object.name}' unbound")
