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
