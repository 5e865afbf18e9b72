"""Pick Photo Pairs (modal, in the Image Editor), Pick This Pair Next, Remove Photo Pair, Export / Import Photo
Pairs: thin shells over addon.photo_pairs. All undoable."""

from bpy.props import FloatVectorProperty, StringProperty

from .base import ClickPickLoop, MimeticOperator


def _head_and_image(context):
    from ..addon.scene import head_root

    skin = head_root(context.active_object)
    space = context.space_data
    image = getattr(space, "image", None) if space is not None and space.type == 'IMAGE_EDITOR' else None
    return skin, image


class _PairOperator(MimeticOperator):
    """Works on the active head and the photo shown in the Image Editor."""

    @classmethod
    def poll(cls, context):
        skin, image = _head_and_image(context)
        return skin is not None and image is not None


class MIMETIC_OT_pick_photo_pairs(ClickPickLoop, _PairOperator):
    """Click on the photo where each asked landmark of the active head is (the header names it); right click or Esc
    ends. From a script: set px (x right, y down from the image's top-left corner) for one pair"""

    bl_idname = "mimetic.pick_photo_pairs"
    bl_label = "Pick Photo Pairs"
    bl_options = {'REGISTER', 'UNDO'}

    px: FloatVectorProperty(name="Pixel", size=2, description="The pixel of one pick (script use)")

    def run(self, context):
        from ..addon.photo_pairs import PhotoPairPicker

        skin, image = _head_and_image(context)
        picker = PhotoPairPicker(skin, image)
        asked = picker.current
        if picker.pick(self.px) is None:
            self.report({'WARNING'}, "every landmark is paired on this photo" if asked is None else
                        f"({self.px[0]:.1f}, {self.px[1]:.1f}) is outside the photo; '{asked}' is not set")
            return {'CANCELLED'}
        self.report({'INFO'}, f"'{asked}' paired; next: {picker.current or 'none (all paired)'}")
        return None

    def invoke(self, context, event):
        from ..addon.photo_pairs import PhotoPairPicker
        from ..core.errors import MimeticError

        area = context.area
        region = None if area is None or area.type != 'IMAGE_EDITOR' else \
            next((r for r in area.regions if r.type == 'WINDOW'), None)
        if region is None:
            self.report({'ERROR'}, "Pick Photo Pairs works in an Image Editor showing a photo")
            return {'CANCELLED'}
        skin, image = _head_and_image(context)
        try:
            self._picker = PhotoPairPicker(skin, image)
        except MimeticError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._area, self._region = area, region
        self._header()
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _header(self):
        name = self._picker.current
        self._area.header_text_set(f"Pair: click where {name} is on the photo; right click or Esc ends"
                                   if name else "Every landmark is paired — right click or Esc ends")

    def _click(self, x, y):
        from ..addon.photo_pairs import view_to_pixel

        px = view_to_pixel(self._picker.image, self._region.view2d.region_to_view(x, y))
        if self._picker.pick(px) is None:
            self.report({'WARNING'}, "the click is outside the photo")


class MIMETIC_OT_select_photo_pair(_PairOperator):
    """Make this landmark the one the next click on the photo pairs (to redo it)"""

    bl_idname = "mimetic.select_photo_pair"
    bl_label = "Pick This Pair Next"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Landmark")

    def run(self, context):
        from ..addon.photo_pairs import PhotoPairPicker

        PhotoPairPicker(*_head_and_image(context)).select(self.name)


class MIMETIC_OT_remove_photo_pair(_PairOperator):
    """Delete this pair from the photo"""

    bl_idname = "mimetic.remove_photo_pair"
    bl_label = "Remove Photo Pair"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Landmark")

    def run(self, context):
        from ..addon.photo_pairs import PhotoPairPicker

        if not PhotoPairPicker(*_head_and_image(context)).remove(self.name):
            self.report({'WARNING'}, f"'{self.name}' has no pair on this photo")
            return {'CANCELLED'}
        return None


class MIMETIC_OT_export_photo_pairs(MimeticOperator):
    """Write the active head's photo pairs as a pairs file (JSON), for `mimetic bake-texture --points`"""

    bl_idname = "mimetic.export_photo_pairs"
    bl_label = "Export Photo Pairs"

    filepath: StringProperty(subtype='FILE_PATH', default="pairs.json")

    @classmethod
    def poll(cls, context):
        from ..addon.scene import head_root

        skin = head_root(context.active_object)
        return skin is not None and len(skin.mimetic.photos) > 0

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        import bpy

        from ..addon.photo_pairs import export_pairs
        from ..addon.scene import head_root

        n = export_pairs(head_root(context.active_object), bpy.path.abspath(self.filepath))
        self.report({'INFO'}, f"{n} pairs written to {self.filepath}")
        return None


class MIMETIC_OT_import_photo_pairs(MimeticOperator):
    """Read a pairs file (JSON) into the active head's photos: the photos are loaded from the file's folder and
    their stored pairs replaced"""

    bl_idname = "mimetic.import_photo_pairs"
    bl_label = "Import Photo Pairs"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(subtype='FILE_PATH')

    @classmethod
    def poll(cls, context):
        from ..addon.scene import head_root

        return head_root(context.active_object) is not None

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        import bpy

        from ..addon.photo_pairs import import_pairs
        from ..addon.scene import head_root

        n = import_pairs(head_root(context.active_object), bpy.path.abspath(self.filepath))
        self.report({'INFO'}, f"{n} pairs read from {self.filepath}")
        return None


CLASSES = (MIMETIC_OT_pick_photo_pairs, MIMETIC_OT_select_photo_pair, MIMETIC_OT_remove_photo_pair,
           MIMETIC_OT_export_photo_pairs, MIMETIC_OT_import_photo_pairs)
