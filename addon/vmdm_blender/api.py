"""Scripting API for bpy scripts (``import vmdm_blender.api as vb``).

    rig = vb.create_smpl_rig()                    # with a mannequin and the ground (mannequin=False, ground=False: without)
    for motion in vb.generate("models/default.pt", {"content": "walk"}, num=3, seed=0):
        vb.bake(motion, rig)                      # one new Action per motion
    vb.retarget_to_rig(rig, bpy.data.objects["metarig"], "rigify_metarig")
    vb.export_fbx("/tmp/walk.fbx", rig)           # mannequin=True: with the body, skinned
    vb.configure_render(engine="AUTO"); vb.frame_camera([rig]); vb.render_frames("/tmp/frames", range(1, 65))
    vb.generate(labels={"content": "walk"}, frames=300,      # 10 s in windows, walking then running
                schedule=vb.parse_schedule("0:content=walk,4:content=run", fps=30, frames=300))
    vb.inbetween_keys(rig)                        # the poses keyed on the rig, in-betweened: a new Action
    vb.follow_curve(bpy.data.objects["BezierCurve"], rig, frames=120)
    vb.regenerate_upper_body(rig, labels={"content": "wave-both-hands"})
    loop = vb.generate(labels={"content": "walk"}, loop=True)[0]   # cyclic: vb.bake makes a cyclic action
    vb.export_fbx("/tmp/walk_ue.fbx", rig, root_motion="ROOT_BONE", engine="UNREAL")  # or IN_PLACE, UNITY
    takes = vb.lay_out_takes(vb.generate(labels={"content": "walk"}, num=3))       # side by side, labelled
    vb.keep_take(takes[1], target=None)           # keeps take 1 (onto target when given), removes the others

Errors are ordinary exceptions (ValueError, OSError, vmdm's); the operators turn them into
Blender reports.
"""
import functools
import json
import os

import bpy
import numpy as np

from . import bake as _bake, export as _export, mannequin as _mannequin, retarget_rig as _retarget, rig as _rig, runtime
from . import root_motion as _root_motion, stage as _stage, takes as _takes

create_smpl_rig = _rig.create_smpl_rig
is_smpl_rig = _rig.is_smpl_rig
bone_map_presets = _retarget.bone_map_presets
save_bone_map = _retarget.save_bone_map  # (bones {smpl joint: bone}, name) -> path of the user preset


def auto_bone_map(armature):
    """The automatic bone map of ``armature`` (bone_automap.py): {"bones", "matched",
    "unmatched_joints", "unmapped_bones", "notes"}."""
    from . import bone_automap

    return bone_automap.auto_bone_map(armature)
save_blend = _export.save_blend
create_mannequin = _mannequin.create_mannequin
find_mannequin = _mannequin.find_mannequin
ensure_ground = _stage.ensure_ground
frame_camera = _stage.frame_camera
configure_render = _stage.configure_render
render_frames = _stage.render_frames
engine_rig = _root_motion.engine_rig
remove_engine_rig = _root_motion.remove_engine_rig

DEFAULT_MODEL_PATH = runtime.DEFAULT_MODEL_PATH
OVERLAP = 16  # frames that each window of a long motion continues from the one before (Model.generate_long's default)


def push_undo(message):
    """An undo step for changes made by a script (operators get theirs from Blender)."""
    if not bpy.app.background and bpy.ops.ed.undo_push.poll():
        bpy.ops.ed.undo_push(message=message)


def check_labels(model, labels):
    """{field: value} with unset fields dropped; raises ValueError naming the model's choices."""
    labels = {k: v for k, v in (labels or {}).items() if v not in (None, "")}
    vocab = model.labels
    for field, value in labels.items():
        if field not in vocab:
            raise ValueError(f"the model has no label field '{field}' (fields: {', '.join(vocab) or 'none'})")
        if value not in vocab[field]:
            raise ValueError(f"'{value}' is not a {field} of this model (known: {', '.join(vocab[field])})")
    return labels


def parse_schedule(text, fps, frames=None, labels=None):
    """The panel's label schedule, ``"SECONDS:field=value[;field=value],..."`` (the CLI's
    ``--schedule`` syntax with times in seconds, e.g. ``"0:content=walk,4:content=run,7:content=kick"``)
    -> [(frame, {field: value})] at ``fps``, read by the core's parser (``vmdm.parse_label_schedule``,
    the rules of ``vmdm sample --schedule``): it must start at 0, with increasing times at least one
    frame apart, each before ``frames`` (the motion's length) when given.  A schedule entry's labels
    override ``labels`` (the panel's choices) for the fields it names.  Raises ValueError with the
    entry at fault."""
    if not fps or fps <= 0:
        raise ValueError(f"the label schedule needs the model's frame rate, got fps={fps!r}")
    if runtime.out_of_process():  # the syntax read here, order and range by `vmdm sample` (engine.py)
        from . import engine

        return engine.parse_schedule(text, fps, frames, labels)
    segments = runtime.get_vmdm().parse_label_schedule(str(text), int(frames or 0), float(fps))
    return [(frame, {**(labels or {}), **entry_labels}) for frame, entry_labels in segments]


def generate(model_path=None, labels=None, num=1, seed=0, frames=0, sampler="ddim", steps=50, eta=0.0,
             guidance=1.0, smooth=None, progress=None, cancel=None, precision="auto", schedule=None, overlap=OVERLAP,
             foot_lock=True, first_row=0, loop=False, travelling=True):
    """Samples ``num`` motions in one batched call; motion i draws the noise of (``seed``,
    ``first_row + i``), so any one of them can be made again alone with ``num=1, first_row=i``, and
    gets ``.seed`` and ``.row`` attributes.  ``smooth`` None: the model's own filter sigma.  labels: {field: value}; fields
    left out or set to None are unconditioned.  ``frames`` 0: the model's window; longer motions,
    and any with a ``schedule`` ([(frame, {field: value})], see :func:`parse_schedule`), are made
    by ``Model.generate_long`` in windows overlapping by ``overlap`` frames.  progress(done, total)
    counts denoising steps (windows for long motions); cancel is a vmdm.CancelToken; precision
    "auto" (bf16 where the CPU has native bf16, else fp32: runtime.resolve_precision), "fp32" or
    "bf16"; foot_lock pins feet in contact (``vmdm.foot_lock``).  ``loop``: cyclic motions
    (``Model.generate_loop``; ``travelling`` False: each comes back to its spot), which
    :func:`bake` makes cyclic actions; a loop has one set of labels, no schedule.  Runs without
    Blender data: safe to call from a worker thread.  With the engine out of process
    (runtime.engine_mode()), ``vmdm sample`` makes them (engine.py; no loops there)."""
    if runtime.out_of_process():
        from . import engine

        return engine.generate(model_path or DEFAULT_MODEL_PATH, labels=labels, num=num, seed=seed, frames=frames,
                               sampler=sampler, steps=steps, eta=eta, guidance=guidance, smooth=smooth,
                               progress=progress, cancel=cancel, precision=precision, schedule=schedule,
                               overlap=overlap, foot_lock=foot_lock, first_row=first_row, loop=loop,
                               travelling=travelling)
    model = runtime.load_model(model_path or DEFAULT_MODEL_PATH)
    labels = check_labels(model, labels)
    sampling = dict(num=num, sampler=sampler, steps=steps, eta=eta, guidance=guidance, seed=seed, smooth=smooth,
                    progress=progress, cancel=cancel, precision=runtime.resolve_precision(precision),
                    foot_lock=foot_lock, first_row=first_row)
    if loop:
        if schedule:
            raise ValueError("a loop has one set of labels: clear the label schedule (or turn Loop off)")
        motions = model.generate_loop(frames, labels=labels, travelling=travelling, **sampling)
    elif schedule or frames > model.meta["window"]:
        schedule = [(int(f), check_labels(model, lab)) for f, lab in schedule] if schedule else None
        motions = model.generate_long(frames or model.meta["window"], schedule=schedule, labels=labels,
                                      overlap=overlap, **sampling)
    else:
        motions = model.sample(labels=labels, frames=frames, **sampling)
    for i, m in enumerate(motions):
        m.seed, m.row = seed, first_row + i
    return motions


def bake(motion, rig=None, name=None, frame_start=1):
    """Bakes a vmdm.Motion onto an SMPL rig (a new one when ``rig`` is None) as a new Action.
    Returns the Action, assigned to ``rig``."""
    rig = rig or create_smpl_rig()
    action = _bake.bake(motion, rig, name=name, frame_start=frame_start)
    push_undo("vMDM: bake motion")
    return action


def import_bvh_retargeted(path, preset, rig=None, asf=None):
    """Reads a BVH (or an AMC with ``asf``), retargets it onto SMPL with a vmdm preset (bandai-namco,
    100style, cmu, mixamo, generic, smpl for a BVH vMDM wrote, or a .json file) and bakes it.
    Returns the Action."""
    vmdm = runtime.get_vmdm()
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such file: {path}")
    motion = vmdm.retarget(path, preset, asf=asf)
    name = _bake.action_name(prefix=os.path.splitext(os.path.basename(path))[0])
    return bake(motion, rig, name=name)


def export_fbx(path, rig=None, mannequin=False, root_motion="NONE", engine="DEFAULT", **overrides):
    """Writes ``rig`` (default: the active armature, else an SMPL rig in the scene) and its current
    action to ``path``, with its mannequin if ``mannequin`` (export.FBX_SETTINGS; ``overrides``
    change them).  ``root_motion``: "NONE" (the pelvis travels), "IN_PLACE" (the travel as custom
    properties) or "ROOT_BONE" (a ``root`` bone carries it); ``engine``: "DEFAULT", "UNREAL" (Z up,
    cm) or "UNITY" (Y up, m); see root_motion.py.  Returns the path."""
    if rig is None:
        active = bpy.context.active_object
        rig = active if active is not None and active.type == "ARMATURE" else next(
            (o for o in bpy.context.scene.objects if is_smpl_rig(o)), None)
    return _export.export_fbx(path, rig, mannequin=mannequin, root_motion=root_motion, engine=engine, **overrides)


def lay_out_takes(motions, origin=(0.0, 0.0, 0.0), spacing=1.5, mannequin=True, ground=True):
    """Each motion on its own new SMPL rig, in a row along X ``spacing`` apart, labelled (takes.py).
    Returns the rigs."""
    rigs = _takes.lay_out(motions, origin, spacing, dict(mannequin=mannequin, ground=ground))
    push_undo("vMDM: lay out takes")
    return rigs


def keep_take(take, target=None, bone_map="auto", twist=False):
    """Keeps the take ``take`` (onto ``target``: an SMPL rig, or any armature through ``bone_map``;
    None: the take's own rig stays) and removes the other takes of its generation.
    Returns (object, Action)."""
    result = _takes.keep_take(take, target, bone_map, twist)
    push_undo("vMDM: keep take")
    return result


def retarget_to_rig(source_rig, target_rig, bone_map="auto", twist=False, plant_feet=True):
    """Transfers the SMPL rig's current action onto ``target_rig`` (see retarget_rig.py).
    bone_map: 'auto', a preset name ('rigify_generated', 'rigify_metarig', 'mixamo', 'unreal',
    'vrm', or one saved with Save Bone Map), a .json path or a dict; twist: also copy each bone's
    twist from SMPL (default: swing only, twist from the parent); plant_feet: hold the feet still
    where the SMPL rig's touch the floor (leg IK).  Returns (action, info)."""
    result = _retarget.retarget_to_rig(source_rig, target_rig, bone_map, twist=twist, plant_feet_on=plant_feet)
    push_undo("vMDM: retarget to rig")
    return result


# --- control: in-betweening keyed poses, following a curve, regenerating the upper body ---------
#
# Each comes in three parts, so that the operators can sample in a worker thread: a ``*_task``
# function reads the Blender data on the main thread and returns a ControlTask; its ``sample``
# uses numpy only (no bpy: safe in a thread); its ``bake`` writes a new Action (main thread).
# ``inbetween`` / ``follow_path`` / ``edit`` are the sampling steps alone (arrays in, motions out),
# and ``inbetween_keys`` / ``follow_curve`` / ``regenerate_upper_body`` do all three for scripts.
# ``sampling`` keywords everywhere: sampler, steps, eta, guidance, seed, smooth, precision (default
# "auto", as in generate), foot_lock, overlap, resample (as vmdm.Model.generate_long).

def scene_fps(scene=None):
    scene = scene or bpy.context.scene
    return scene.render.fps / scene.render.fps_base


def _check_fps(model_path, scene):
    """Keys and actions are read frame by frame: the scene must run at the model's rate."""
    fps, model_fps = scene_fps(scene), runtime.model_meta(model_path)["fps"]
    if abs(fps - model_fps) > 1e-3:
        raise ValueError(f"the scene runs at {fps:g} fps and the model at {model_fps:g} fps; set the "
                         f"scene's frame rate to {model_fps:g} (Output Properties > Format)")


class ControlTask:
    """A control operation: ``sample(progress, cancel)`` -> [vmdm.Motion] (thread-safe; progress
    counts windows, cancel takes effect between windows), ``bake(motions, rig)`` -> the new Action,
    starting at ``frame_start``."""

    def __init__(self, kind, work, frame_start, seed=0):
        self.kind, self.work, self.frame_start, self.seed = kind, work, frame_start, seed

    def sample(self, progress=None, cancel=None):
        return self.work(progress=progress, cancel=cancel)

    def bake(self, motions, rig):
        motion = motions[0]
        name = _bake.action_name(motion.labels, self.seed, prefix=self.kind)
        action = _bake.bake(motion, rig, name=name, frame_start=self.frame_start, seed=self.seed)
        action["vmdm_control"] = self.kind
        return action

    def run(self, rig, undo_message, progress=None, cancel=None):
        action = self.bake(self.sample(progress, cancel), rig)
        push_undo(undo_message)
        return action


def _controlled(method, model_path, labels, sampling, *args, **kw):
    if runtime.out_of_process():
        from . import engine

        return engine.controlled(method, model_path or DEFAULT_MODEL_PATH, labels, sampling, *args, **kw)
    model = runtime.load_model(model_path or DEFAULT_MODEL_PATH)
    sampling = dict(sampling, precision=runtime.resolve_precision(sampling.get("precision", "auto")))
    motions = getattr(model, method)(*args, labels=check_labels(model, labels), **kw, **sampling)
    for i, m in enumerate(motions):
        m.seed, m.row = sampling.get("seed", 0), sampling.get("first_row", 0) + i
    return motions


def inbetween(model_path, key_poses, key_trans, key_frames, labels=None, frames=0, progress=None, cancel=None,
              **sampling):
    """A motion through keyed poses (``vmdm.Model.inbetween``): key_poses (K, 24, 3) axis-angle,
    key_trans (K, 3) pelvis positions (Y up), key_frames (K,) increasing output frames from 0;
    ``frames`` 0: up to the last key (at least the model's window).  No Blender data: thread-safe."""
    return _controlled("inbetween", model_path, labels, sampling, np.asarray(key_poses, dtype=np.float64),
                       np.asarray(key_trans, dtype=np.float64), [int(f) for f in key_frames], frames=frames,
                       progress=progress, cancel=cancel)


def inbetween_task(rig, model_path=None, labels=None, scene=None, **sampling):
    """Reads the poses keyed on the SMPL rig ``rig`` (every frame where its action has a key of
    some bone, the pose Blender shows there) into the ControlTask that fills the frames between the
    first and the last key."""
    model_path = model_path or DEFAULT_MODEL_PATH
    if not is_smpl_rig(rig):
        raise ValueError("select the SMPL rig whose poses you keyed")
    action = rig.animation_data.action if rig.animation_data else None
    if action is None:
        raise ValueError(f"'{rig.name}' plays no action: key two or more poses on it first")
    frames = _bake.keyed_frames(rig)
    if len(frames) < 2:
        raise ValueError(f"key at least two poses on '{rig.name}' (its action '{action.name}' has keys at "
                         f"{'frame %d' % frames[0] if frames else 'no frame'})")
    _check_fps(model_path, scene)
    poses, trans = _bake.read_motion(rig, frames)
    key_frames = [f - frames[0] for f in frames]
    work = functools.partial(inbetween, model_path, poses, trans, key_frames, labels=labels,
                             frames=key_frames[-1] + 1, **sampling)
    return ControlTask("inbetween", work, frames[0], sampling.get("seed", 0))


def inbetween_keys(rig, model_path=None, labels=None, progress=None, cancel=None, **sampling):
    """The poses keyed on ``rig``, in-betweened: a new Action (assigned) from the first key to the
    last that keeps the keyed poses and fills every frame between."""
    return inbetween_task(rig, model_path, labels, **sampling).run(rig, "vMDM: in-between keys", progress, cancel)


def _polyline_order(n, edges, name):
    """Vertex indices along the one spline of a curve's wire mesh (the first point first; a closed
    spline ends where it began)."""
    adj = [[] for _ in range(n)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    ends = [v for v in range(n) if len(adj[v]) == 1]
    if any(len(a) not in (1, 2) for a in adj) or len(ends) not in (0, 2):
        raise ValueError(f"the curve '{name}' is not one spline; follow path needs a single open or closed spline")
    start = ends[0] if ends else 0
    order, prev, v = [start], None, start
    while True:
        nxt = sorted(u for u in adj[v] if u != prev)
        if not nxt or (prev is not None and nxt[0] == start and not ends):
            break
        prev, v = v, nxt[0]
        order.append(v)
        if v == start:
            break
    if len(set(order)) != n:
        raise ValueError(f"the curve '{name}' is not one spline; follow path needs a single open or closed spline")
    if not ends:
        order.append(start)
    return order


def curve_path(curve, frames, rig=None, depsgraph=None):
    """(frames, 2): the evaluated ``curve`` (modifiers and all, world space) from its first point to
    its last at equal steps of its length on the floor, as floor positions (x, z) in vMDM axes
    relative to ``rig``'s armature (the world without one): the root path of ``follow_path``, so
    the rig's pelvis walks along the curve wherever the rig stands.  Heights are dropped."""
    axes = runtime.geometry().axes

    if curve is None or curve.type != "CURVE":
        raise ValueError("select a Curve object (the path to follow)")
    if frames < 2:
        raise ValueError(f"a path needs at least 2 frames, got {frames}")
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    ev = curve.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    try:
        n = len(mesh.vertices)
        co = np.empty(3 * n, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        edges = np.empty(2 * len(mesh.edges), dtype=np.int64)
        mesh.edges.foreach_get("vertices", edges)
        faces = len(mesh.polygons)
        world = np.array(ev.matrix_world)
    finally:
        ev.to_mesh_clear()
    if faces:
        raise ValueError(f"the curve '{curve.name}' has a bevel or an extrusion; follow path needs a plain curve "
                         f"(Object Data Properties > Geometry: Extrude and Depth 0)")
    if n < 2:
        raise ValueError(f"the curve '{curve.name}' has no points")
    order = _polyline_order(n, edges.reshape(-1, 2).tolist(), curve.name)
    p = co.reshape(-1, 3)[order] @ world[:3, :3].T + world[:3, 3]
    if rig is not None:
        inv = np.linalg.inv(np.array(rig.matrix_world))
        p = p @ inv[:3, :3].T + inv[:3, 3]
    floor = axes.points_from_blender(p)[:, [0, 2]]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(floor, axis=0), axis=1))])
    if s[-1] < 1e-4:
        raise ValueError(f"the curve '{curve.name}' has no length on the floor")
    at = np.linspace(0.0, s[-1], int(frames))
    return np.stack([np.interp(at, s, floor[:, 0]), np.interp(at, s, floor[:, 1])], axis=1)


def follow_path(model_path, path, labels=None, frames=0, progress=None, cancel=None, **sampling):
    """A motion whose pelvis follows ``path`` (F, 2) floor positions (x, z; NaN rows free), as
    ``vmdm.Model.follow_path``.  No Blender data: thread-safe."""
    return _controlled("follow_path", model_path, labels, sampling, np.asarray(path, dtype=np.float64),
                       frames=frames, progress=progress, cancel=cancel)


def _frames_of(model_path, frames):
    return int(frames) if frames and frames > 0 else int(runtime.model_meta(model_path)["window"])


def follow_path_task(curve, rig=None, model_path=None, labels=None, frames=0, **sampling):
    """The ControlTask of a motion of ``frames`` frames (0: the model's window) along ``curve``;
    ``rig`` None: for a new rig at the world origin."""
    model_path = model_path or DEFAULT_MODEL_PATH
    path = curve_path(curve, _frames_of(model_path, frames), rig)
    work = functools.partial(follow_path, model_path, path, labels=labels, **sampling)
    return ControlTask("path", work, 1, sampling.get("seed", 0))


def follow_curve(curve, rig=None, model_path=None, labels=None, frames=0, progress=None, cancel=None, **sampling):
    """A motion whose root follows ``curve`` over ``frames`` frames, baked onto ``rig`` (a new SMPL
    rig when None) as a new Action, which is returned."""
    rig = rig or create_smpl_rig()
    task = follow_path_task(curve, rig, model_path, labels, frames, **sampling)
    return task.run(rig, "vMDM: follow path", progress, cancel)


def action_motion(rig, frames=None, scene=None):
    """The action ``rig`` (an SMPL rig) plays, read back as a vmdm.Motion at the scene's frame rate,
    over ``frames`` (Blender frames; default: every frame of the action's range)."""
    geometry = runtime.geometry()
    if not is_smpl_rig(rig):
        raise ValueError("select the SMPL rig whose action is to be edited")
    action = rig.animation_data.action if rig.animation_data else None
    if action is None:
        raise ValueError(f"'{rig.name}' plays no action (generate or import a motion first)")
    if frames is None:
        start, end = action.frame_range
        frames = range(int(round(start)), int(round(end)) + 1)
    poses, trans = _bake.read_motion(rig, frames)
    try:
        labels = dict(json.loads(action.get("vmdm_labels", "{}")))
    except (TypeError, ValueError):
        labels = {}
    return geometry.Motion(poses=poses, trans=trans, fps=scene_fps(scene), labels=labels,
                           source=f"Blender action '{action.name}'")


def edit(model_path, source, keep_joints="legs", labels=None, progress=None, cancel=None, **sampling):
    """Keeps ``keep_joints`` (indices or names / groups: "legs" keeps the pelvis, so the root path,
    too) of ``source`` (a vmdm.Motion at the model's frame rate) at every frame and regenerates the
    rest with ``labels`` (``vmdm.Model.edit``).  No Blender data: thread-safe."""
    model_fps = runtime.model_meta(model_path or DEFAULT_MODEL_PATH)["fps"]
    if abs(float(source.fps) - model_fps) > 1e-3:
        raise ValueError(f"the source motion runs at {source.fps:g} fps, the model at {model_fps:g}")
    return _controlled("edit", model_path, labels, sampling, source, keep_joints, progress=progress, cancel=cancel)


def regenerate_task(rig, model_path=None, labels=None, keep="legs", scene=None, **sampling):
    """The ControlTask that keeps ``keep`` of the action ``rig`` plays and regenerates the rest."""
    model_path = model_path or DEFAULT_MODEL_PATH
    if not isinstance(keep, str):
        keep_joints = [int(j) for j in keep]
    elif runtime.out_of_process():
        keep_joints = keep  # names and groups: `vmdm sample --keep-joints` reads them
    else:
        keep_joints = runtime.get_vmdm()._core.joints_from_names(keep)
    source = action_motion(rig, scene=scene)
    if source.num_frames < 2:
        raise ValueError(f"the action '{rig.animation_data.action.name}' is a single frame; edit a motion")
    _check_fps(model_path, scene)
    start = int(round(rig.animation_data.action.frame_range[0]))
    work = functools.partial(edit, model_path, source, keep_joints, labels=labels, **sampling)
    return ControlTask("upper", work, start, sampling.get("seed", 0))


def regenerate_upper_body(rig, model_path=None, labels=None, keep="legs", progress=None, cancel=None, **sampling):
    """The action ``rig`` plays with its legs (and root) kept and the upper body regenerated with
    ``labels``: a new Action on the same frames, assigned and returned."""
    task = regenerate_task(rig, model_path, labels, keep, **sampling)
    return task.run(rig, "vMDM: regenerate upper body", progress, cancel)
