"""Registration: every class list joined in one place (props → operators → panels)."""
from __future__ import annotations

import bpy

from . import operators, panels
from .blender import props
from .operators import jobs

_classes = props.classes + operators.classes + panels.classes
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


@bpy.app.handlers.persistent
def _before_file_load(*_args):
    """A new .blend replaces the scene a job writes to: its worker process goes first."""
    jobs.stop_all_jobs()


def register():
    _register_classes()
    props.attach()
    bpy.types.TOPBAR_MT_file_import.append(operators.menu_import)
    bpy.app.handlers.load_pre.append(_before_file_load)


def unregister():
    if _before_file_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_before_file_load)
    jobs.stop_all_jobs()
    bpy.types.TOPBAR_MT_file_import.remove(operators.menu_import)
    props.detach()
    _unregister_classes()
