"""Run inside Blender: `blender -b --python blender_inspect.py -- MODEL.glb OUT.json`.

Imports the GLB the way a user would (File › Import › glTF) and writes what reached Blender:
face count, smooth shading, where the material's base colour comes from, the object's size.
"""

import json
import sys

import bpy
import numpy

if not hasattr(numpy, "bool"):
    # Debian's Blender 3.4 glTF importer still says `np.bool`, which Debian's NumPy 1.24 removed.
    numpy.bool = bool

model, report = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=model)
meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
obj = meshes[0]
data = obj.data
material = obj.active_material
base_colour_from = None
image_size = None
if material is not None and material.use_nodes:
    principled = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    links = principled.inputs["Base Color"].links
    if links:
        source = links[0].from_node
        while source.type not in ("TEX_IMAGE", "VERTEX_COLOR", "ATTRIBUTE") and source.inputs and any(
                i.links for i in source.inputs):
            source = next(i.links[0].from_node for i in source.inputs if i.links)
        base_colour_from = source.type
        if source.type == "TEX_IMAGE" and source.image is not None:
            image_size = list(source.image.size)
with open(report, "w") as handle:
    json.dump({
        "objects": len(meshes),
        "faces": len(data.polygons),
        "triangles": all(len(p.vertices) == 3 for p in data.polygons),
        "smooth_fraction": sum(p.use_smooth for p in data.polygons) / max(1, len(data.polygons)),
        "custom_normals": bool(data.has_custom_normals),
        "colour_attributes": [a.name for a in data.color_attributes],
        "base_colour_from": base_colour_from,
        "image_size": image_size,
        "dimensions": list(obj.dimensions),
        "min_z": min((obj.matrix_world @ v.co).z for v in data.vertices),
    }, handle)
