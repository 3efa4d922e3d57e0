"""Where bpy differs between the Blender versions we support (3.4 legacy add-on; 4.2 LTS, 4.3
(Debian 13), 4.5 LTS and 5.x extensions), in one place — no version checks elsewhere.

* Node trees: Blender < 5.0 creates a material's or world's tree only on ``use_nodes = True``;
  5.x always has one and deprecates ``use_nodes`` (to be removed in 6.0).
* EEVEE: the engine id is ``BLENDER_EEVEE`` in 3.x and 5.x, ``BLENDER_EEVEE_NEXT`` in 4.2–4.5.
* Extensions: 4.2+ installs this add-on as ``bl_ext.<repo>.momo_prt``; 3.4–4.1 only as a
  legacy add-on.
* UI: ``layout.progress`` exists from 4.0 (before: a slider of the progress property);
  ``Operator.poll_message_set`` from 3.0.
* Node-group sockets: ``NodeTree.interface`` from 4.0 (before: ``inputs`` / ``outputs``).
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


def draw_progress(layout, owner, prop: str, text: str) -> None:
    """A progress bar of ``owner.prop`` (a 0–1 factor) with ``text``."""
    if hasattr(layout, "progress"):          # Blender 4.0+
        layout.progress(factor=getattr(owner, prop), text=text)
    else:
        layout.prop(owner, prop, text="Progress", slider=True)


def set_poll_message(cls, text: str) -> None:
    """The tooltip saying why an operator is greyed out (Blender 3.0+)."""
    if hasattr(cls, "poll_message_set"):
        cls.poll_message_set(text)


def new_group_socket(node_group, in_out: str, socket_type: str, name: str) -> None:
    """Add a group input (``in_out="INPUT"``) or output socket to a node group."""
    if hasattr(node_group, "interface"):     # Blender 4.0+
        node_group.interface.new_socket(name, in_out=in_out, socket_type=socket_type)
    else:
        (node_group.inputs if in_out == "INPUT" else node_group.outputs).new(socket_type, name)
