"""Sidebar panels of the "Scan Plan" tab and the viewport overlay of the registration graph."""

import bpy

from . import overlay, sidebar

classes = sidebar.classes
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    overlay.register()


def unregister():
    overlay.unregister()
    _unregister_classes()
