"""What is around the rigs when one looks at a motion: a ground plane, a camera that frames every
rig over the whole motion, and render settings for quick previews.

* The ground is a checkerboard of 0.5 m tiles at z = 0 (the floor of vMDM's motions), made once per
  scene: sliding feet show against the tiles, and in a render the body's shadow meets the foot
  where it touches the floor.  Its faces carry two materials, so the squares show in Workbench
  (no textures needed) and in Cycles alike.
* Previews render with Workbench when Blender can make an OpenGL context (a separate ``blender -b``
  probe answers that, since a failing context can end the process), otherwise with Cycles on the
  CPU at few samples and no denoising (Debian's Blender has no OpenImageDenoise).
"""
import math
import os
import subprocess

import bmesh
import bpy
import numpy as np
from mathutils import Vector

GROUND_TAG = "vmdm_ground"  # custom property on the ground object
GROUND_MATERIALS = (("vMDM Ground Light", (0.80, 0.80, 0.78, 1.0)), ("vMDM Ground Dark", (0.60, 0.61, 0.62, 1.0)))
BACKGROUND = (0.32, 0.34, 0.38)
BODY_PADDING = 0.15  # metres around the bones that the camera keeps in view (the mannequin's bulk)
VIEW_DIRECTION = (0.35, -1.0, 0.45)  # from the rigs towards the camera: in front, a little to the left, above


def find_ground(scene):
    return next((o for o in scene.objects if GROUND_TAG in o), None)


def ensure_ground(scene=None, size=40.0, tile=0.5):
    """The scene's ground plane (``size`` metres square, centred at the origin): the one made
    before if the scene has it, else a new one linked to the scene's own collection."""
    scene = scene or bpy.context.scene
    existing = find_ground(scene)
    if existing is not None:
        return existing
    n = max(1, int(round(size / tile)))
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=n, y_segments=n, size=0.5 * n * tile)
    for face in bm.faces:
        c = face.calc_center_median()
        face.material_index = (math.floor(c.x / tile) + math.floor(c.y / tile)) % 2
    # A closed slab (top at z = 0): an open plane's edges would cast Workbench's shadow volumes.
    walls = bmesh.ops.extrude_face_region(bm, geom=list(bm.faces))["geom"]
    bmesh.ops.translate(bm, vec=(0.0, 0.0, -0.05), verts=[v for v in walls if isinstance(v, bmesh.types.BMVert)])
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    mesh = bpy.data.meshes.new("vMDM Ground")
    bm.to_mesh(mesh)
    bm.free()
    for name, rgba in GROUND_MATERIALS:
        mesh.materials.append(material(name, rgba, roughness=0.8))
    obj = bpy.data.objects.new("vMDM Ground", mesh)
    obj[GROUND_TAG] = True
    scene.collection.objects.link(obj)
    return obj


def _new_material(name, rgba, roughness=0.6):
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = rgba  # Workbench and the viewport's Solid mode
    mat.roughness = roughness
    mat.use_nodes = True  # Cycles and EEVEE
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = rgba
        bsdf.inputs["Roughness"].default_value = roughness
    return mat


def material(name, rgba, roughness=0.6):
    """The material called ``name``, made (for Workbench and Cycles) if there is none."""
    return bpy.data.materials.get(name) or _new_material(name, rgba, roughness)


# --- camera ------------------------------------------------------------------------------------

def view_points(objects, frames, scene=None):
    """(N, 3) world points to keep in view, as Blender evaluates ``objects`` at ``frames``: the
    heads and tails of an armature's bones, the bounding-box corners of anything else."""
    scene = scene or bpy.context.scene
    keep = scene.frame_current
    points = []
    for f in frames:
        scene.frame_set(int(f))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for obj in objects:
            ev = obj.evaluated_get(depsgraph)
            M = ev.matrix_world
            if ev.type == "ARMATURE":
                for pb in ev.pose.bones:
                    points += [M @ pb.head, M @ pb.tail]
            else:
                points += [M @ Vector(c) for c in ev.bound_box]
    scene.frame_set(keep)
    return np.array(points)


def frame_camera(objects, frames=None, scene=None, direction=VIEW_DIRECTION, lens=40.0, margin=1.05, name="vMDM Camera"):
    """Points the scene camera (made if the scene has none) along -``direction`` at ``objects``
    (rigs, and anything else to keep in view) and moves it back until every bone of the rigs at
    every frame (default: the scene's range, every 4th frame) and the other objects' bounds,
    padded by BODY_PADDING, are in the picture with ``margin``.  Returns the camera object."""
    scene = scene or bpy.context.scene
    if frames is None:
        frames = range(scene.frame_start, scene.frame_end + 1, 4)
    points = view_points(objects, list(frames) + [scene.frame_end], scene)
    cam = scene.camera
    if cam is None:
        cam = bpy.data.objects.new(name, bpy.data.cameras.new(name))
        scene.collection.objects.link(cam)
        scene.camera = cam
    cam.data.lens = lens
    cam.data.sensor_fit = "HORIZONTAL"
    cam.data.clip_end = 1000.0
    forward = -Vector(direction).normalized()
    right = forward.cross(Vector((0.0, 0.0, 1.0))).normalized()
    up = right.cross(forward)
    tan_x = 0.5 * cam.data.sensor_width / lens / margin
    tan_y = tan_x * scene.render.resolution_y / scene.render.resolution_x
    # Aim at the middle of the points as the camera sees them across and up, then back off until
    # each point (with its padding) is inside the frame: |across| + pad <= tan * depth.
    across, high, depth = (points @ np.array(v) for v in (right, up, forward))
    centre = Vector(right * (across.min() + across.max()) / 2 + up * (high.min() + high.max()) / 2
                    + forward * (depth.min() + depth.max()) / 2)
    c_across, c_high, c_depth = centre.dot(right), centre.dot(up), centre.dot(forward)
    need = np.maximum((np.abs(across - c_across) + BODY_PADDING) / tan_x,
                      (np.abs(high - c_high) + BODY_PADDING) / tan_y) - (depth - c_depth)
    cam.location = centre - forward * float(need.max())
    cam.rotation_mode = "QUATERNION"
    cam.rotation_quaternion = forward.to_track_quat("-Z", "Y")
    return cam


# --- render settings ---------------------------------------------------------------------------

_opengl = None


def opengl_available():
    """Whether this Blender can make an OpenGL context (Workbench and EEVEE need one), asked of a
    separate ``blender -b`` that renders an 8x8 Workbench image; the answer is kept."""
    global _opengl
    if _opengl is None:
        code = ("import bpy, sys\ns = bpy.context.scene\ns.render.engine = 'BLENDER_WORKBENCH'\n"
                "s.render.resolution_x = s.render.resolution_y = 8\nbpy.ops.render.render()\nsys.exit(0)")
        try:
            proc = subprocess.run([bpy.app.binary_path, "-b", "--factory-startup", "-noaudio", "--python-exit-code", "1",
                                   "--python-expr", code], capture_output=True, timeout=120)
            _opengl = proc.returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            _opengl = False
    return _opengl


ENGINES = {"WORKBENCH": "BLENDER_WORKBENCH", "CYCLES": "CYCLES"}


def configure_render(scene=None, engine="AUTO", resolution=(640, 360), samples=16):
    """Preview render settings: ``engine`` 'WORKBENCH', 'CYCLES' (CPU, ``samples``, no denoising)
    or 'AUTO' (Workbench when OpenGL works).  Makes a world and, for Cycles, a sun if the scene has
    none.  Returns the engine used ('WORKBENCH' or 'CYCLES')."""
    scene = scene or bpy.context.scene
    if engine == "AUTO":
        engine = "WORKBENCH" if opengl_available() else "CYCLES"
    if engine not in ENGINES:
        raise ValueError(f"unknown render engine '{engine}' (AUTO, WORKBENCH or CYCLES)")
    r = scene.render
    r.engine = ENGINES[engine]
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    r.film_transparent = False
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    scene.view_settings.view_transform = "Standard"  # the materials' colours as they are
    if scene.world is None:
        scene.world = bpy.data.worlds.new("vMDM World")
    scene.world.color = BACKGROUND
    if engine == "WORKBENCH":
        shading = scene.display.shading
        shading.light = "STUDIO"
        shading.studio_light = "outdoor.sl"  # bright and even; shipped with Blender
        shading.color_type = "MATERIAL"
        shading.show_shadows = True
        shading.shadow_intensity = 0.5
        shading.show_cavity = False
        scene.display.light_direction = (0.45, -0.5, -0.74)  # shadows fall behind the rigs, to their right
        scene.display.shadow_shift = 0.15
        scene.display.shadow_focus = 0.2
        scene.display.render_aa = "FXAA"
    else:
        c = scene.cycles
        c.device = "CPU"
        c.samples = samples
        c.use_adaptive_sampling = True
        c.use_denoising = False  # Debian's Blender is built without OpenImageDenoise
        c.max_bounces = 3
        scene.world.use_nodes = True
        bg = scene.world.node_tree.nodes.get("Background")
        if bg is not None:
            bg.inputs["Color"].default_value = (*BACKGROUND, 1.0)
            bg.inputs["Strength"].default_value = 0.5
        if not any(o.type == "LIGHT" for o in scene.objects):
            sun = bpy.data.objects.new("vMDM Sun", bpy.data.lights.new("vMDM Sun", "SUN"))
            sun.data.energy = 1.5
            sun.data.angle = math.radians(3.0)
            sun.rotation_euler = (math.radians(40.0), 0.0, math.radians(30.0))
            scene.collection.objects.link(sun)
    return engine


def render_frames(directory, frames, scene=None, prefix="frame_"):
    """Renders ``frames`` with the scene's settings to DIRECTORY/<prefix>NNNN.png, numbered from 0
    in order (so video encoders read them as a sequence).  Returns the paths."""
    scene = scene or bpy.context.scene
    os.makedirs(directory, exist_ok=True)
    keep, keep_path = scene.frame_current, scene.render.filepath
    paths = []
    try:
        for i, f in enumerate(frames):
            scene.frame_set(int(f))
            path = os.path.join(directory, f"{prefix}{i:04d}.png")
            scene.render.filepath = path
            bpy.ops.render.render(write_still=True)
            paths.append(path)
    finally:
        scene.render.filepath = keep_path
        scene.frame_set(keep)
    return paths
