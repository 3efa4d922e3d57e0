"""Batched, multi-threaded ray casts through a Geometry Nodes *Raycast* modifier.

Blender has no Python batch API for ``BVHTree.ray_cast``; its Geometry Nodes Raycast
node is one: a C++ loop over a whole point cloud, spread over all cores, using the same
kernel BVH as ``mathutils.bvhtree``. Each ray is one point of a temporary mesh whose
position is the ray origin and whose ``momo_prt_dir`` attribute is the direction; the
modifier stores ``Is Hit`` in the ``momo_prt_hit`` attribute, read back with
``foreach_get``. The two objects live in a temporary collection of the current scene
(only a scene's own depsgraph evaluates modifiers), hidden in the viewport, and are
removed with their data when the caster is closed.
"""
from __future__ import annotations

import numpy as np

from . import compat

DIR_ATTRIBUTE = "momo_prt_dir"
HIT_ATTRIBUTE = "momo_prt_hit"


def _enabled(sockets, name):
    """The visible socket called ``name`` (Blender < 4 keeps one hidden socket per data type)."""
    for s in sockets:
        if s.name == name and getattr(s, "enabled", True):
            return s
    raise KeyError(name)


def _node_group(bpy, occluder):
    ng = bpy.data.node_groups.new("momo_prt raycast", "GeometryNodeTree")
    for in_out in ("INPUT", "OUTPUT"):
        compat.new_group_socket(ng, in_out, "NodeSocketGeometry", "Geometry")
    nodes, links = ng.nodes, ng.links
    group_in, group_out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    target = nodes.new("GeometryNodeObjectInfo")
    target.inputs["Object"].default_value = occluder
    direction = nodes.new("GeometryNodeInputNamedAttribute")
    direction.data_type = "FLOAT_VECTOR"
    direction.inputs["Name"].default_value = DIR_ATTRIBUTE
    cast = nodes.new("GeometryNodeRaycast")
    cast.inputs["Ray Length"].default_value = 3.0e38
    store = nodes.new("GeometryNodeStoreNamedAttribute")
    store.data_type, store.domain = "BOOLEAN", "POINT"
    store.inputs["Name"].default_value = HIT_ATTRIBUTE
    links.new(target.outputs["Geometry"], cast.inputs["Target Geometry"])
    links.new(_enabled(direction.outputs, "Attribute"), cast.inputs["Ray Direction"])
    links.new(group_in.outputs[0], store.inputs["Geometry"])
    links.new(cast.outputs["Is Hit"], _enabled(store.inputs, "Value"))
    links.new(store.outputs["Geometry"], group_out.inputs[0])
    return ng


def _set_points(mesh, origins):
    mesh.clear_geometry()
    mesh.vertices.add(len(origins))
    flat = np.ascontiguousarray(origins, np.float32).ravel()
    position = mesh.attributes.get("position")
    if position is not None and position.data_type == "FLOAT_VECTOR":   # fast path, Blender ≥ 3.5
        position.data.foreach_set("vector", flat)
    else:
        mesh.vertices.foreach_set("co", flat)


class BatchRayCaster:
    """Closest-hit ray casts against one triangle mesh; use as a context manager.

    ``hits(origins, directions)`` → (R,) bool, True where the ray hits the mesh at any
    positive distance (the same answer as ``BVHTree.ray_cast(o, d)[0] is not None`` on
    generic geometry; rays lying in a triangle's plane may differ, the node's triangle
    test being watertight). Coordinates are single precision, as in every Blender BVH.
    If the temporary objects disappear between two calls (an undo while a modal
    operator waits), the next call builds them again.
    """

    def __init__(self, points, triangles):
        import bpy            # bpy-only path: raycast imports this module where only mathutils is loaded
        self._bpy = bpy
        self._points = np.asarray(points, np.float64).tolist()
        self._triangles = np.asarray(triangles).tolist()
        self._ids = None
        self._build()

    def _build(self):
        bpy = self._bpy
        collection = bpy.data.collections.new("momo_prt raycast")
        bpy.context.scene.collection.children.link(collection)
        mesh = bpy.data.meshes.new("momo_prt occluder")
        mesh.from_pydata(self._points, [], self._triangles)
        occluder = bpy.data.objects.new("momo_prt occluder", mesh)
        rays = bpy.data.objects.new("momo_prt rays", bpy.data.meshes.new("momo_prt rays"))
        for obj in (occluder, rays):
            obj.display_type = "BOUNDS"
            collection.objects.link(obj)
            try:
                obj.hide_set(True)       # not drawn; a hidden object is still evaluated
            except RuntimeError:         # not in the active view layer: then only drawn as a box
                pass
        group = _node_group(bpy, occluder)
        rays.modifiers.new("momo_prt raycast", "NODES").node_group = group
        self._ids = (collection, occluder, rays, group)

    def _alive(self):
        try:
            return all(i.name is not None for i in self._ids)
        except ReferenceError:
            return False

    def hits(self, origins, directions) -> np.ndarray:
        origins = np.asarray(origins).reshape(-1, 3)
        if len(origins) == 0:
            return np.zeros(0, bool)
        if not self._alive():
            self._discard()
            self._build()
        rays = self._ids[2]
        mesh = rays.data
        _set_points(mesh, origins)
        mesh.attributes.new(DIR_ATTRIBUTE, "FLOAT_VECTOR", "POINT").data.foreach_set(
            "vector", np.ascontiguousarray(directions, np.float32).ravel())
        mesh.update()
        depsgraph = self._bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        evaluated = rays.evaluated_get(depsgraph).data
        if len(evaluated.vertices) != len(origins) or HIT_ATTRIBUTE not in evaluated.attributes:
            raise RuntimeError("Geometry Nodes ray cast did not evaluate")
        out = np.zeros(len(origins), bool)
        evaluated.attributes[HIT_ATTRIBUTE].data.foreach_get("value", out)
        return out

    def _discard(self):
        """Remove whatever of our datablocks still exists."""
        data = self._bpy.data
        collection, occluder, rays, group = self._ids
        for obj, store in ((rays, data.objects), (occluder, data.objects), (group, data.node_groups),
                           (collection, data.collections)):
            try:
                mesh = getattr(obj, "data", None)
                store.remove(obj)
                if mesh is not None:
                    data.meshes.remove(mesh)
            except ReferenceError:
                pass
        self._ids = None

    def close(self):
        if self._ids is not None:
            self._discard()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
