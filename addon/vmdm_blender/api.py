"""Scripting API for bpy scripts (``import vmdm_blender.api as vb``).

    rig = vb.create_smpl_rig()                    # with a mannequin and the ground (mannequin=False, ground=False: without)
    for motion in vb.generate("models/default.pt", {"content": "walk"}, num=3, seed=0):
        vb.bake(motion, rig)                      # one new Action per motion
    vb.retarget_to_rig(rig, bpy.data.objects["metarig"], "rigify_metarig")
    vb.export_fbx("/tmp/walk.fbx", rig)           # mannequin=True: with the body, skinned
    vb.configure_render(engine="AUTO"); vb.frame_camera([rig]); vb.render_frames("/tmp/frames", range(1, 65))

Errors are ordinary exceptions (ValueError, OSError, vmdm's); the operators turn them into
Blender reports.
"""
import os

import bpy

from . import bake as _bake, export as _export, mannequin as _mannequin, retarget_rig as _retarget, rig as _rig, runtime
from . import stage as _stage

create_smpl_rig = _rig.create_smpl_rig
is_smpl_rig = _rig.is_smpl_rig
bone_map_presets = _retarget.bone_map_presets
save_blend = _export.save_blend
create_mannequin = _mannequin.create_mannequin
find_mannequin = _mannequin.find_mannequin
ensure_ground = _stage.ensure_ground
frame_camera = _stage.frame_camera
configure_render = _stage.configure_render
render_frames = _stage.render_frames

DEFAULT_MODEL_PATH = runtime.DEFAULT_MODEL_PATH


def push_undo(message):
    """An undo step for changes made by a script (operators get theirs from Blender)."""
    if not bpy.app.background and bpy.ops.ed.undo_push.poll():
        bpy.ops.ed.undo_push(message=message)


def generate(model_path=None, labels=None, num=1, seed=0, frames=0, sampler="ddim", steps=50, eta=0.0,
             guidance=1.0, smooth=1.0, progress=None, cancel=None, precision="fp32"):
    """Samples ``num`` motions in one batched call; motion i uses seed ``seed + i`` (so any one of
    them can be made again alone) and gets a ``.seed`` attribute.  labels: {field: value}; fields
    left out or set to None are unconditioned.  progress(done, total) counts denoising steps; cancel
    is a vmdm.CancelToken; precision "fp32" or "bf16".  Runs without Blender data: safe to call
    from a worker thread."""
    model = runtime.load_model(model_path or DEFAULT_MODEL_PATH)
    labels = {k: v for k, v in (labels or {}).items() if v not in (None, "")}
    vocab = model.labels
    for field, value in labels.items():
        if field not in vocab:
            raise ValueError(f"the model has no label field '{field}' (fields: {', '.join(vocab) or 'none'})")
        if value not in vocab[field]:
            raise ValueError(f"'{value}' is not a {field} of this model (known: {', '.join(vocab[field])})")
    motions = model.sample(num=num, labels=labels, sampler=sampler, steps=steps, eta=eta, guidance=guidance,
                           seed=seed, smooth=smooth, frames=frames, progress=progress, cancel=cancel,
                           precision=precision)
    for i, m in enumerate(motions):
        m.seed = seed + i
    return motions


def bake(motion, rig=None, name=None, frame_start=1):
    """Bakes a vmdm.Motion onto an SMPL rig (a new one when ``rig`` is None) as a new Action.
    Returns the Action, assigned to ``rig``."""
    rig = rig or create_smpl_rig()
    action = _bake.bake(motion, rig, name=name, frame_start=frame_start)
    push_undo("vMDM: bake motion")
    return action


def import_bvh_retargeted(path, preset, rig=None, asf=None):
    """Reads a BVH (or an AMC with ``asf``), retargets it onto SMPL with a vmdm preset
    (bandai-namco, 100style, cmu, mixamo, generic or a .json file) and bakes it.  Returns the Action."""
    vmdm = runtime.get_vmdm()
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such file: {path}")
    motion = vmdm.retarget(path, preset, asf=asf)
    name = _bake.action_name(prefix=os.path.splitext(os.path.basename(path))[0])
    return bake(motion, rig, name=name)


def export_fbx(path, rig=None, mannequin=False, **overrides):
    """Writes ``rig`` (default: the active armature, else an SMPL rig in the scene) and its current
    action to ``path``, with its mannequin if ``mannequin`` (export.FBX_SETTINGS; ``overrides``
    change them).  Returns the path."""
    if rig is None:
        active = bpy.context.active_object
        rig = active if active is not None and active.type == "ARMATURE" else next(
            (o for o in bpy.context.scene.objects if is_smpl_rig(o)), None)
    return _export.export_fbx(path, rig, mannequin=mannequin, **overrides)


def retarget_to_rig(source_rig, target_rig, bone_map="auto", twist=False):
    """Transfers the SMPL rig's current action onto ``target_rig`` (see retarget_rig.py).
    bone_map: 'auto', a preset name ('rigify_metarig', 'mixamo'), a .json path or a dict;
    twist: also copy each bone's twist from SMPL (default: swing only, twist from the parent).
    Returns (action, info)."""
    result = _retarget.retarget_to_rig(source_rig, target_rig, bone_map, twist=twist)
    push_undo("vMDM: retarget to rig")
    return result
