"""The muscle editor's actions on the active muscle curve: mirror it onto its twin, add a fibre, delete a fibre.

Each works on the curve data, which edit mode holds elsewhere until it is left: an operator started in edit mode
leaves it, edits, and enters it again, so neither the viewport edit nor this one is lost.
"""

import contextlib

import bpy
from bpy.props import FloatProperty, IntProperty

from ..core.errors import MimeticError
from .base import MimeticOperator


@contextlib.contextmanager
def _object_mode(context, obj):
    editing = obj.mode == 'EDIT'
    if editing:
        bpy.ops.object.mode_set(mode='OBJECT')
    try:
        yield
    finally:
        if editing:
            bpy.ops.object.mode_set(mode='EDIT')


def _refresh(op, skin):
    """A posed head follows the edit (the ellipsoids already do). The edit is done and stays; a pose that fails
    (another muscle broken, say) is a warning, not a cancel."""
    from ..addon import pose

    if pose.is_posed(skin) and skin.mimetic.auto_pose:
        try:
            pose.apply_pose(skin)
        except MimeticError as e:
            op.report({'WARNING'}, f"edited, but the head could not be posed again: {e}")


class _MuscleOperator(MimeticOperator):
    @classmethod
    def poll(cls, context):
        from ..addon.muscles import is_muscle

        return is_muscle(context.active_object)

    def muscle(self, context):
        from ..addon.muscles import head_of_muscle

        return head_of_muscle(context.active_object)


class MIMETIC_OT_mirror_muscle(_MuscleOperator):
    """Copy the active muscle onto its twin on the other side (_L to _R or _R to _L), mirrored through the skull's
    mid-plane: fibres, parameters and connections"""

    bl_idname = "mimetic.mirror_muscle"
    bl_label = "Mirror Muscle"
    bl_options = {'REGISTER', 'UNDO'}

    def run(self, context):
        from ..addon.muscles import mirror_muscle

        skin, obj = self.muscle(context)
        with _object_mode(context, obj):
            twin = mirror_muscle(obj)
        _refresh(self, skin)
        self.report({'INFO'}, f"Mirrored '{obj.mimetic.muscle.name}' onto '{twin.mimetic.muscle.name}'")


class MIMETIC_OT_add_fibre(_MuscleOperator):
    """Add a fibre to the active muscle: a copy of the fibre nearest the 3D cursor, set beside it"""

    bl_idname = "mimetic.add_fibre"
    bl_label = "Add Fibre"
    bl_options = {'REGISTER', 'UNDO'}

    offset: FloatProperty(name="Offset", description="Distance of the new fibre from the one it copies",
                          default=0.002, min=0.0002, soft_max=0.01, subtype='DISTANCE', unit='LENGTH')

    def run(self, context):
        import numpy as np

        from ..addon.muscles import add_fibre

        skin, obj = self.muscle(context)
        cursor = np.linalg.inv(np.array(skin.matrix_world)) @ np.array([*context.scene.cursor.location, 1.0])
        with _object_mode(context, obj):
            index = add_fibre(obj, cursor[:3], self.offset)
        _refresh(self, skin)
        self.report({'INFO'}, f"Added fibre {index} to '{obj.mimetic.muscle.name}'")


class MIMETIC_OT_delete_fibre(_MuscleOperator):
    """Delete the active fibre (the spline last selected in edit mode) of the active muscle; a muscle keeps at least
    one fibre"""

    bl_idname = "mimetic.delete_fibre"
    bl_label = "Delete Fibre"
    bl_options = {'REGISTER', 'UNDO'}

    fibre: IntProperty(name="Fibre", description="Index of the fibre to delete; -1: the active spline", default=-1,
                       min=-1)

    def run(self, context):
        from ..addon.muscles import active_fibre, delete_fibre

        skin, obj = self.muscle(context)
        with _object_mode(context, obj):
            index = self.fibre if self.fibre >= 0 else active_fibre(obj)
            if index is None:
                raise MimeticError(f"muscle '{obj.mimetic.muscle.name}': no fibre is active (click one in edit "
                                   f"mode, or give the fibre's index)")
            delete_fibre(obj, index)
        _refresh(self, skin)
        self.report({'INFO'}, f"Deleted fibre {index} of '{obj.mimetic.muscle.name}'")
