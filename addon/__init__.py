"""The bridge between Blender data and core arrays: property groups, scene conversion, the CLI, registration."""

from . import properties

CLASSES = properties.CLASSES


def register_properties():
    properties.register_properties()


def unregister_properties():
    properties.unregister_properties()
