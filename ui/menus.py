"""The Add > Mesh entry."""

import bpy


def draw_add_mesh(self, context):
    self.layout.operator("mimetic.add_head", text="Mimetic Head", icon='USER')


def register_menus():
    bpy.types.VIEW3D_MT_mesh_add.append(draw_add_mesh)


def unregister_menus():
    bpy.types.VIEW3D_MT_mesh_add.remove(draw_add_mesh)
