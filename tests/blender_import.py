"""Run by Blender's Python (bpy): import a USD file and dump what Blender plays.

Usage: BLENDER_PYTHON blender_import.py FILE.usd OUT.npz FRAME [FRAME ...]
Writes, per mesh object, its modifier types and, at each frame, its world-space vertex positions and its
corner normals (object space, Blender's corner order).
"""

import sys

import bpy
import numpy as np

path, out, *frames = sys.argv[1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=path)
scene = bpy.context.scene
result = {}
for obj in scene.objects:
    if obj.type != "MESH":
        continue
    result[f"{obj.name}:modifiers"] = np.array([m.type for m in obj.modifiers])
    for frame in frames:
        scene.frame_set(int(float(frame)), subframe=float(frame) % 1.0)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        local = np.array([v.co[:] for v in mesh.vertices], dtype=np.float64)
        world = np.array(evaluated.matrix_world, dtype=np.float64)
        result[f"{obj.name}:{frame}"] = local @ world[:3, :3].T + world[:3, 3]
        result[f"{obj.name}:{frame}:normals"] = np.array([c.vector[:] for c in mesh.corner_normals], dtype=np.float64)
        evaluated.to_mesh_clear()
np.savez(out, **result)
