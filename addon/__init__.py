"""The bridge between Blender data and core arrays: property groups, scene conversion, the CLI, registration."""

CLASSES = ()


def register_properties():
    pass


def unregister_properties():
    pass
