"""The one operator base: `execute` runs `self.run(context)` and turns a MimeticError into a report and a clean cancel.

Subclasses build everything before they link anything into the scene (addon.scene.write_head is all-or-nothing), so a
cancelled operator leaves the file as it found it. Other exceptions are bugs and propagate with their traceback.
"""

import bpy

from ..core.errors import MimeticError


class MimeticOperator(bpy.types.Operator):
    """Base of every Mimetic operator (not registered itself): implement `run(context)`, return None or a set."""

    def run(self, context):
        raise NotImplementedError

    def execute(self, context):
        try:
            result = self.run(context)
        except MimeticError as e:
            # report() also prints the line to the console, which is the log in background mode.
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return {'FINISHED'} if result is None else result


class ClickPickLoop:
    """The modal loop of a pick tool (mixed into an operator): a left click inside the editor's main region calls
    `self._click(x, y)` (region pixels) and updates the header; right click or Esc ends; Ctrl+Z is held back (undo
    under a running pick would pull the data from under it); anything else - navigation, clicks on the sidebar to
    redo a name - passes through. The operator's invoke sets self._area and self._region and implements _header()
    and _click()."""

    def _header(self):
        raise NotImplementedError

    def _click(self, x, y):
        raise NotImplementedError

    def modal(self, context, event):
        if event.type in {'RIGHTMOUSE', 'ESC'} and event.value == 'PRESS':
            self._area.header_text_set(None)
            return {'FINISHED'}
        if event.type == 'Z' and event.ctrl:
            self.report({'WARNING'}, "end the pick (right click or Esc) before undoing")
            return {'RUNNING_MODAL'}
        region = self._region
        x, y = event.mouse_x - region.x, event.mouse_y - region.y
        inside = 0 <= x < region.width and 0 <= y < region.height
        if event.type == 'LEFTMOUSE' and event.value == 'PRESS' and inside:
            self._click(x, y)
            self._header()
            self._area.tag_redraw()
            return {'RUNNING_MODAL'}
        if event.type == 'LEFTMOUSE' and event.value == 'RELEASE':
            self._header()
        return {'PASS_THROUGH'}
