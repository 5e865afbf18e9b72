"""Pose and Reset Pose: the head's pose properties through the engine's static solve into the skin, and back."""

from ..core.errors import MimeticError
from .base import MimeticOperator


def _active_head(context):
    from ..addon.scene import head_root

    obj = context.active_object
    skin = head_root(obj)
    if skin is None:
        raise MimeticError("no Mimetic head is active (select its skin or any part of it)" if obj is None else
                           f"object '{obj.name}' is not part of a Mimetic head")
    return skin


class MIMETIC_OT_pose_head(MimeticOperator):
    """Pose the active head: solve the skin's equilibrium for its muscle contractions, protrusions and jaw"""

    bl_idname = "mimetic.pose_head"
    bl_label = "Pose"
    bl_options = {'REGISTER', 'UNDO'}

    def run(self, context):
        from ..addon import pose

        skin = _active_head(context)
        timings = pose.apply_pose(skin)
        skin.mimetic.pose_error = ""
        solve = timings.get("solve_s")
        self.report({'INFO'}, f"Posed '{skin.name}'" + (f" (static solve {solve * 1000:.0f} ms)" if solve else
                                                        " (rest pose)"))


class MIMETIC_OT_reset_pose(MimeticOperator):
    """Put the active head back at rest: the skin's rest positions exactly, the jaw closed, every muscle relaxed"""

    bl_idname = "mimetic.reset_pose"
    bl_label = "Reset Pose"
    bl_options = {'REGISTER', 'UNDO'}

    def run(self, context):
        from ..addon import pose

        skin = _active_head(context)
        pose.reset_pose(skin)
        skin.mimetic.pose_error = ""
