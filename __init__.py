"""momo_prt: fit a Morphable Model with self-shadowing (MoMo-PRT) to a face photo.

Blender 4.2+ loads this folder as an extension (blender_manifest.toml); Blender
3.4+ as a legacy add-on (bl_info). ``core`` is importable without Blender: this
file does not import bpy at module level.
"""

bl_info = {
    "name": "MoMo-PRT: face reconstruction with self-shadowing",
    "author": "momo_prt developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "File > Import > Morphable Model; View3D > Sidebar > MoMo-PRT",
    "description": "Import Morphable Models (BFM / scalismo-faces HDF5) and fit them with "
                   "precomputed radiance transfer",
    "category": "Import-Export",
}


def register():
    from . import addon       # bpy-only: the package itself (core, the CLI) imports without Blender
    addon.register()


def unregister():
    from . import addon
    addon.unregister()
