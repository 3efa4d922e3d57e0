"""blender/compat.py: the version differences, on this tier's Blender (4.2.23, 5.0.1, 5.3.1)."""
import bpy

from momo_prt.blender import compat


def test_node_tree_of_world_and_material_without_deprecated_use_nodes(recwarn):
    for block in (bpy.data.worlds.new("w"), bpy.data.materials.new("m")):
        nodes, links = compat.node_tree(block)
        assert block.node_tree is not None and nodes == block.node_tree.nodes
        assert len(compat.node_tree(block, clear=True)[0]) == 0
    if bpy.app.version >= (5, 0, 0):       # 5.x has trees already: no use_nodes, no warning
        assert not [w for w in recwarn if "use_nodes" in str(w.message)]


def test_eevee_engine_id_is_valid_here():
    engine = compat.eevee_engine()
    bpy.context.scene.render.engine = engine
    assert bpy.context.scene.render.engine == engine
    assert compat.has_extensions() == (bpy.app.version >= (4, 2, 0))
