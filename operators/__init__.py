"""One module per user action; thin: validate, call addon/core, report."""

CLASSES = ()
