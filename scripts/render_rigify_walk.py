"""Renders docs/img/rigify_walk.png: a character on Rigify's generated rig playing a Bandai-Namco
walk retargeted to SMPL by vMDM and then onto the rig's FK controls (Retarget to Rig, planted feet),
with the add-on's mannequin body skinned to the rig's DEF- bones; three moments of the walk side
by side (three copies of the rig, each at its own frame), Workbench.

    blender -b --python scripts/render_rigify_walk.py -- [CLIP.bvh] [OUT.png]

(PYTHONPATH=build/python:addon; CLIP defaults to ../shared's dataset-1_walk_normal_001.bvh.)
"""
import os
import sys

import bpy  # first: bpy as a Python module puts Blender's own modules (addon_utils) on sys.path
import addon_utils
from mathutils import Vector

import vmdm_blender
from vmdm_blender import api, mannequin, retarget_rig, stage

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
clip = argv[0] if argv else os.path.join(ROOT, "..", "shared", "data", "bandai-namco", "dataset-1", "data",
                                         "dataset-1_walk_normal_001.bvh")
out = os.path.abspath(argv[1] if len(argv) > 1 else os.path.join(ROOT, "docs", "img", "rigify_walk.png"))

bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()
addon_utils.enable("rigify", default_set=True)
scene = bpy.context.scene
smpl = api.create_smpl_rig(mannequin=False, ground=False)
api.import_bvh_retargeted(clip, "bandai-namco", rig=smpl)
smpl.hide_render = True
smpl.hide_set(True)

bpy.ops.object.armature_human_metarig_add()
meta = bpy.context.active_object
bpy.ops.pose.rigify_generate()
rig = bpy.context.active_object
meta.hide_render = True
meta.hide_set(True)
action, info = api.retarget_to_rig(smpl, rig, "rigify_generated")
print(f"retargeted onto '{rig.name}': {len(info['controls'])} FK controls keyed, feet planted on "
      f"{info['planted']} frames")
bones = retarget_rig.resolve_bone_map(rig, "rigify_generated")[0]
body = mannequin.create_mannequin(rig, bones=bones, groups={j: b.replace("ORG-", "DEF-") for j, b in bones.items()})

# Three moments of the walk side by side: copies of the rig, each playing the action through an NLA
# strip shifted so that the rendered frame shows its own moment, placed 1.1 m apart.
shown = scene.frame_start + 40
offsets = (-12, 0, 12)
rigs = []
for k, off in enumerate(offsets):
    r = rig if k == 0 else rig.copy()
    if k:
        scene.collection.objects.link(r)
        b = body.copy()
        scene.collection.objects.link(b)
        b.parent = r
        b.modifiers["Armature"].object = r
    r.animation_data.action = None
    strip = r.animation_data.nla_tracks.new().strips.new("walk", int(action.frame_range[0]) - off, action)
    strip.extrapolation = "HOLD"
    r.hide_render = True  # the bones: the body shows the pose
    rigs.append(r)
stage.ensure_ground(scene)
scene.frame_set(shown)
for k, r in enumerate(rigs):
    bpy.context.view_layer.update()
    here = r.matrix_world @ r.pose.bones["torso"].head
    r.location += Vector(((k - 1) * 1.1 - here.x, -here.y, 0.0))
stage.configure_render(scene, "WORKBENCH", resolution=(640, 360))
scene.display.shading.show_cavity = True
scene.frame_set(shown)
cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
scene.collection.objects.link(cam)
scene.camera = cam
cam.data.lens = 50.0
look = Vector((0.0, 0.0, 0.95))
cam.location = look + Vector((0.45, -1.0, 0.22)).normalized() * 7.6
cam.rotation_mode = "QUATERNION"
cam.rotation_quaternion = (look - cam.location).to_track_quat("-Z", "Y")
os.makedirs(os.path.dirname(out), exist_ok=True)
scene.render.filepath = out
scene.render.image_settings.compression = 100
bpy.ops.render.render(write_still=True)
print(f"wrote {out} ({os.path.getsize(out) // 1024} KiB)")
