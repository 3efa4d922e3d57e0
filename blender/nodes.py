"""Shader node trees of materials and worlds (Blender < 5.0 creates them on request)."""
from __future__ import annotations


def node_tree(datablock, clear=False):
    """(nodes, links) of a material's or world's node tree, created if needed; emptied on ``clear``."""
    if datablock.node_tree is None:
        datablock.use_nodes = True
    nodes, links = datablock.node_tree.nodes, datablock.node_tree.links
    if clear:
        nodes.clear()
    return nodes, links
