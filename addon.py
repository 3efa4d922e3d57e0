"""Registration: every class list joined in one place (props → operators → panels)."""
from __future__ import annotations

import bpy

from . import operators, panels
from .blender import props

_classes = props.classes + operators.classes + panels.classes
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    props.attach()
    bpy.types.TOPBAR_MT_file_import.append(operators.menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(operators.menu_import)
    props.detach()
    _unregister_classes()
