"""Blender side of the FK reference test (run by tests/python/test_blender_fk.py).

Builds an SMPL rest armature from the embedded rest joints, poses it with rotations made by
mathutils (not by vMDM), lets Blender evaluate the armature, and writes pose-bone heads and
vMDM's FK for the same poses to a JSON file.  Also proves vmdm._core imports inside Blender.
"""
import json
import math
import sys

import bpy
import numpy as np
from mathutils import Matrix, Vector

import vmdm
from vmdm import axes

out_path = sys.argv[sys.argv.index("--") + 1]
skel = vmdm.skeleton("smpl24")
names, parents, rest = skel.names, skel.parents, skel.rest_joints
C = Matrix(axes.YUP_TO_BLENDER.tolist())

bpy.ops.wm.read_factory_settings(use_empty=True)
arm_data = bpy.data.armatures.new("SMPL")
arm = bpy.data.objects.new("SMPL", arm_data)
bpy.context.scene.collection.objects.link(arm)
bpy.context.view_layer.objects.active = arm
bpy.ops.object.mode_set(mode="EDIT")
children = {j: [c for c in range(len(names)) if parents[c] == j] for j in range(len(names))}
for j, name in enumerate(names):
    b = arm_data.edit_bones.new(name)
    head = C @ Vector(rest[j])
    # Tail towards the first child (any tail works: poses are conjugated into each bone's rest frame).
    tail = C @ Vector(rest[children[j][0]]) if children[j] else head + Vector((0.0, 0.0, 0.05))
    if (tail - head).length < 1e-3:
        tail = head + Vector((0.0, 0.0, 0.05))
    b.head, b.tail, b.roll = head, tail, 0.3 * j  # arbitrary rolls on purpose
    if parents[j] >= 0:
        b.parent = arm_data.edit_bones[names[parents[j]]]
bpy.ops.object.mode_set(mode="POSE")

rng = np.random.default_rng(0)
num_poses = 6
poses = np.zeros((num_poses, len(names), 3))
for f in range(1, num_poses):
    axes_ = rng.normal(size=(len(names), 3))
    axes_ /= np.linalg.norm(axes_, axis=1, keepdims=True)
    angles = rng.uniform(0, math.pi, size=(len(names), 1))
    if f == num_poses - 1:
        angles[:] = math.pi - 1e-4
    poses[f] = axes_ * angles
trans = rng.normal(size=(num_poses, 3)) * 0.5

blender_heads = []
for f in range(num_poses):
    for j, name in enumerate(names):
        pb = arm.pose.bones[name]
        B = pb.bone.matrix_local.to_3x3()  # rest orientation of the bone in armature space
        aa = Vector(poses[f, j])
        R = Matrix.Rotation(aa.length, 3, aa.normalized()) if aa.length > 0 else Matrix.Identity(3)
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = (B.inverted() @ (C @ R @ C.transposed()) @ B).to_quaternion()
        if parents[j] < 0:
            pb.location = B.inverted() @ (C @ Vector(trans[f]) - pb.bone.head_local)
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    arm_eval = arm.evaluated_get(depsgraph)
    blender_heads.append([list(arm_eval.matrix_world @ arm_eval.pose.bones[n].head) for n in names])

ours = axes.points_to_blender(vmdm.fk(poses, trans))
json.dump({"blender": blender_heads, "vmdm": ours.tolist(), "module": vmdm._core.__file__}, open(out_path, "w"))
print("fk_reference: wrote", out_path)
