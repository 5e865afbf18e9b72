"""Eyes: add a gaze target in front of the head, aim the eyes at it now (addon.eyes)."""

import numpy as np

from ..addon.scene import active_head
from .base import MimeticOperator

# How far in front of the eyes a new target is placed (m): a conversation partner's distance.
TARGET_DISTANCE = 1.0


class MIMETIC_OT_add_gaze_target(MimeticOperator):
    """Add an Empty in front of the active head's eyes and make it the gaze target (move it to direct the gaze)"""

    bl_idname = "mimetic.add_gaze_target"
    bl_label = "Add Gaze Target"
    bl_options = {'REGISTER', 'UNDO'}

    def run(self, context):
        import bpy

        from ..addon import eyes
        from ..core.errors import MimeticError

        skin = active_head(context)
        centres = eyes.eye_centres(skin)
        if not centres or not eyes.eye_objects(skin):
            raise MimeticError(f"head '{skin.name}' has no eyes to look at a target")
        mid = np.mean(list(centres.values()), axis=0)
        local = mid + np.array([0.0, -TARGET_DISTANCE, 0.0])       # straight ahead: the eyes look along -Y
        world = eyes.parent_world(skin) @ np.array(skin.matrix_basis, float) @ np.append(local, 1.0)
        empty = bpy.data.objects.new(f"{skin.mimetic.head_name or skin.name}_gaze_target", None)
        empty.empty_display_type = 'SPHERE'
        empty.empty_display_size = 0.03
        empty.location = [float(x) for x in world[:3]]
        (skin.users_collection[0] if skin.users_collection else context.scene.collection).objects.link(empty)
        context.view_layer.update()          # its world matrix, which aiming reads
        skin.mimetic.eyes.gaze_target = empty
        note = skin.mimetic.eyes.note
        if note:
            self.report({'WARNING'}, note)


class MIMETIC_OT_aim_eyes(MimeticOperator):
    """Turn the active head's eyes toward its gaze target now (clamped to the eyes' range) and set up the eye and
    mouth materials"""

    bl_idname = "mimetic.aim_eyes"
    bl_label = "Aim Eyes"
    bl_options = {'REGISTER', 'UNDO'}

    def run(self, context):
        from ..addon import eyes

        skin = active_head(context)
        context.view_layer.update()          # the target's world matrix after a move from Python
        eyes.ensure_shading(skin)
        note = eyes.aim_eyes(skin)
        skin.mimetic.eyes.note = note
        if note:
            self.report({'WARNING'}, note)
        else:
            self.report({'INFO'}, f"eyes of '{skin.name}' aimed at '{skin.mimetic.eyes.gaze_target.name}'")
