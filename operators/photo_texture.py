"""Bake Photo Texture and Re-bake Photo Texture (issue 13, paper §3.2): thin shells over addon.texture. Undoable; a
photo, pair or camera that cannot be used is reported and leaves the head and its material as they were."""

from bpy.props import BoolProperty, IntProperty, StringProperty

from .base import MimeticOperator


def _summary(report):
    tex = report["texture"]
    bake = tex["bake"]
    rms = ", ".join(f"{c['photo']} {c['rms_px']:.1f} px" for c in tex.get("calibration", []))
    return (f"{bake['photos']} photos -> {bake['resolution']} px atlas, {100 * bake['covered_fraction']:.0f}% of the "
            f"layout seen" + (f"; clicks {rms}" if rms else "") + f"; {report['seconds']:.1f} s")


class MIMETIC_OT_bake_photo_texture(MimeticOperator):
    """Texture the active head from photos of the person: each photo's camera from its point pairs, refined by the
    photos' agreement, all photos baked into one atlas on the head's UV layout, on a new material (the old one is
    kept)"""

    bl_idname = "mimetic.bake_photo_texture"
    bl_label = "Bake Photo Texture"
    bl_options = {'REGISTER', 'UNDO'}

    photos: StringProperty(name="Photos", subtype='DIR_PATH',
                           description="The folder of photos (empty with no pairs file: the head's photos)")
    points_path: StringProperty(name="Point Pairs", subtype='FILE_PATH',
                                description="JSON of each photo's pairs: a landmark (or head-frame point) and its "
                                            "pixel on the photo; at least 6 per photo. Empty: the pairs picked on "
                                            "the head's photos in the Image Editor")
    resolution: IntProperty(name="Resolution", default=2048, min=64, max=16384, description="The atlas's side")
    pack: BoolProperty(name="Pack", default=True,
                       description="Pack the atlas into the .blend (off: save it as a PNG beside the .blend)")
    refine: BoolProperty(name="Refine Cameras", default=True,
                         description="Align the photos to each other after the clicks (photo-consistency)")

    @classmethod
    def poll(cls, context):
        from ..addon.scene import head_root

        return head_root(context.active_object) is not None

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def run(self, context):
        import os

        import bpy

        from ..addon import texture
        from ..addon.scene import head_root

        skin = head_root(context.active_object)
        out_dir = None if self.pack else (os.path.dirname(bpy.data.filepath) or None)
        report = texture.bake_photo_texture(skin, bpy.path.abspath(self.photos) if self.photos else None,
                                            bpy.path.abspath(self.points_path) if self.points_path else None,
                                            resolution=self.resolution, pack=self.pack or out_dir is None,
                                            out_dir=out_dir, refine=self.refine)
        self.report({'INFO'}, f"'{skin.name}': {_summary(report)}")
        return None


class MIMETIC_OT_rebake_photo_texture(MimeticOperator):
    """Bake the head's photos again through their stored cameras onto the mesh as it is now (after a decimation, a
    fit or any edit), with no new clicks"""

    bl_idname = "mimetic.rebake_photo_texture"
    bl_label = "Re-bake Photo Texture"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        from ..addon.scene import head_root

        skin = head_root(context.active_object)
        return skin is not None and skin.get("mimetic_photo_texture") is not None

    def run(self, context):
        from ..addon import texture
        from ..addon.scene import head_root

        skin = head_root(context.active_object)
        report = texture.rebake_photo_texture(skin)
        self.report({'INFO'}, f"'{skin.name}': {_summary(report)}")
        return None


CLASSES = (MIMETIC_OT_bake_photo_texture, MIMETIC_OT_rebake_photo_texture)
