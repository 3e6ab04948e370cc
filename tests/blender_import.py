"""Runs inside Blender (`blender -b --factory-startup --python tests/blender_import.py -- OUT.json RENDER.png RENDER_GLB GLB...`):
imports each GLB with Blender's own glTF importer and writes what a 3D artist would look at
(objects, parents, UV layers, what feeds each material's Base Color, image sizes) to OUT.json,
then renders RENDER_GLB with Cycles at low samples to RENDER.png. tests/test_clients.py reads both."""

import json
import sys

import bpy
import numpy
from mathutils import Vector

# Debian 12's Blender 3.4 glTF importer still uses `np.bool`, which Debian 12's numpy 1.24 removed
# ("AttributeError: module 'numpy' has no attribute 'bool'"); the alias it meant is the builtin.
if not hasattr(numpy, "bool"):
    numpy.bool = bool


def reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def material_info(material):
    info = {"name": material.name if material else None}
    if material is None or not material.use_nodes:
        return info
    bsdf = next((n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        return info
    links = bsdf.inputs["Base Color"].links
    if links:
        node = links[0].from_node
        info["base_color_from"] = node.type
        if node.type == "TEX_IMAGE" and node.image is not None:
            info["image_size"] = list(node.image.size)
    return info


def describe(path):
    reset()
    bpy.ops.import_scene.gltf(filepath=path)
    objects = []
    for ob in bpy.context.scene.objects:
        entry = {"name": ob.name, "type": ob.type, "parent": ob.parent.name if ob.parent else None}
        if ob.type == "MESH":
            entry["uv_layers"] = len(ob.data.uv_layers)
            entry["faces"] = len(ob.data.polygons)
            entry["materials"] = [material_info(slot.material) for slot in ob.material_slots]
        objects.append(entry)
    return objects


def render(path, out_png, size=96):
    """Cycles, a few samples, a sun and a camera framing the imported meshes' bounding box."""
    reset()
    bpy.ops.import_scene.gltf(filepath=path)
    scene = bpy.context.scene
    corners = [ob.matrix_world @ Vector(c) for ob in scene.objects if ob.type == "MESH" for c in ob.bound_box]
    lo = Vector(min(c[i] for c in corners) for i in range(3))
    hi = Vector(max(c[i] for c in corners) for i in range(3))
    centre, extent = (lo + hi) / 2, (hi - lo).length
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.location = centre + Vector((0.8, -1.0, 0.6)).normalized() * extent * 1.6
    camera.rotation_euler = (centre - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", type="SUN"))
    sun.rotation_euler = camera.rotation_euler
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("world")
    world.color = (0.8, 0.8, 0.8)
    scene.world = world
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 8
    scene.cycles.use_denoising = False  # Debian builds Cycles without OpenImageDenoise
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.filepath = out_png
    bpy.ops.render.render(write_still=True)


def main():
    args = sys.argv[sys.argv.index("--") + 1 :]
    out_json, out_png, render_glb, glbs = args[0], args[1], args[2], args[3:]
    report = {path: describe(path) for path in glbs}
    with open(out_json, "w") as fh:
        json.dump(report, fh, indent=1)
    render(render_glb, out_png)


main()
