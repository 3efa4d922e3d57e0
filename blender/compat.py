"""Where bpy differs between the Blender versions we support (3.4 legacy add-on; 4.2 LTS, 4.3
(Debian 13), 4.5 LTS and 5.x extensions), in one place — no version checks elsewhere.

* Node trees: Blender < 5.0 creates a material's or world's tree only on ``use_nodes = True``;
  5.x always has one and deprecates ``use_nodes`` (to be removed in 6.0).
* EEVEE: the engine id is ``BLENDER_EEVEE`` in 3.x and 5.x, ``BLENDER_EEVEE_NEXT`` in 4.2–4.5.
* Extensions: 4.2+ installs this add-on as ``bl_ext.<repo>.momo_prt``; 3.4–4.1 only as a
  legacy add-on.
"""
from __future__ import annotations

import bpy


def node_tree(datablock, clear=False):
    """(nodes, links) of a material's or world's node tree, created if needed; emptied on ``clear``."""
    if datablock.node_tree is None:
        datablock.use_nodes = True
    nodes, links = datablock.node_tree.nodes, datablock.node_tree.links
    if clear:
        nodes.clear()
    return nodes, links


def eevee_engine() -> str:
    """The render engine id of EEVEE in this Blender."""
    items = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    return "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in items else "BLENDER_EEVEE"


def has_extensions() -> bool:
    """Whether this Blender has the extension system (4.2+)."""
    return bpy.app.version >= (4, 2, 0)
