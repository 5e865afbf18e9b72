"""One module per user action; thin: validate, call addon/core, report."""

from . import fit_skull, landmarks, photo_pairs, photo_texture
from .add_head import MIMETIC_OT_add_head
from .bake_speech import MIMETIC_OT_bake_speech, MIMETIC_OT_remove_speech
from .build_muscles import MIMETIC_OT_build_muscles
from .edit_muscles import MIMETIC_OT_add_fibre, MIMETIC_OT_delete_fibre, MIMETIC_OT_mirror_muscle
from .gaze import MIMETIC_OT_add_gaze_target, MIMETIC_OT_aim_eyes
from .live_preview import MIMETIC_OT_live_preview
from .pose_head import MIMETIC_OT_pose_head, MIMETIC_OT_reset_pose
from .render_mesh import MIMETIC_OT_bind_render_mesh, MIMETIC_OT_unbind_render_mesh
from .scan import MIMETIC_OT_clean_scan, MIMETIC_OT_decimate_scan, MIMETIC_OT_make_head_from_scan

CLASSES = (MIMETIC_OT_add_head, MIMETIC_OT_build_muscles, MIMETIC_OT_pose_head, MIMETIC_OT_reset_pose,
           MIMETIC_OT_mirror_muscle, MIMETIC_OT_add_fibre, MIMETIC_OT_delete_fibre, MIMETIC_OT_bake_speech,
           MIMETIC_OT_remove_speech, MIMETIC_OT_live_preview, MIMETIC_OT_clean_scan, MIMETIC_OT_decimate_scan,
           MIMETIC_OT_make_head_from_scan, MIMETIC_OT_bind_render_mesh, MIMETIC_OT_unbind_render_mesh,
           MIMETIC_OT_add_gaze_target, MIMETIC_OT_aim_eyes, *landmarks.CLASSES, *fit_skull.CLASSES,
           *photo_texture.CLASSES, *photo_pairs.CLASSES)
