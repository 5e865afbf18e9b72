"""One module per user action; thin: validate, call addon/core, report."""

from .add_head import MIMETIC_OT_add_head

CLASSES = (MIMETIC_OT_add_head,)
