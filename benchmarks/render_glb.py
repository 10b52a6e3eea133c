"""Run inside Blender: `blender -b --python benchmarks/render_glb.py -- MODEL.glb OUT.png [SIZE]`.

Imports an export the way a user would (File › Import › glTF) and renders it with its texture,
flat lit (Workbench), from four sides around its up axis a little above it and once from below,
side by side in one PNG: what a person sees in Blender, underside included.
"""

import math
import os
import sys

import bpy
import numpy
from mathutils import Vector

if not hasattr(numpy, "bool"):
    numpy.bool = bool  # Debian's Blender 3.4 glTF importer still says `np.bool`

arguments = sys.argv[sys.argv.index("--") + 1:]
model, out = arguments[0], arguments[1]
size = int(arguments[2]) if len(arguments) > 2 else 320
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=model)
meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
corners = [o.matrix_world @ Vector(c) for o in meshes for c in o.bound_box]
low = Vector([min(c[i] for c in corners) for i in range(3)])
high = Vector([max(c[i] for c in corners) for i in range(3)])
centre, radius = (low + high) / 2, (high - low).length / 2

scene = bpy.context.scene
scene.render.engine = "BLENDER_WORKBENCH"
scene.display.shading.light = "FLAT"
scene.display.shading.color_type = "TEXTURE"
scene.render.resolution_x = scene.render.resolution_y = size
scene.render.film_transparent = False
scene.world = bpy.data.worlds.new("grey")
scene.world.color = (0.8, 0.8, 0.8)
camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
scene.collection.objects.link(camera)
scene.camera = camera
camera.data.angle = math.radians(40)
distance = radius / math.sin(math.radians(20)) * 1.05

# Blender's glTF import turns glTF's +Y up into Blender's +Z up.
views = [(math.radians(a), math.radians(20)) for a in (0, 90, 180, 270)] + [(0.0, math.radians(-70))]
tiles = []
for index, (azimuth, elevation) in enumerate(views):
    offset = Vector((math.cos(elevation) * math.sin(azimuth), -math.cos(elevation) * math.cos(azimuth),
                     math.sin(elevation)))
    camera.location = centre + distance * offset
    camera.rotation_euler = (centre - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.render.filepath = f"{out}.view{index}.png"
    bpy.ops.render.render(write_still=True)
    tiles.append(bpy.data.images.load(scene.render.filepath))

strip = numpy.concatenate([numpy.array(t.pixels[:]).reshape(size, size, 4) for t in tiles], axis=1)
for index in range(len(views)):
    os.remove(f"{out}.view{index}.png")  # the tiles: only the strip is kept
image = bpy.data.images.new("strip", width=size * len(tiles), height=size)
image.pixels = strip.ravel().tolist()
image.filepath_raw = out
image.file_format = "PNG"
image.save()
