"""Operators (``bpy.ops.vmdm.*``).  Each one reports problems with ``self.report({'ERROR'}, ...)``
and returns {'CANCELLED'}; a Python traceback only reaches the console for a genuine bug.
vmdm is imported lazily, when an operator runs, so the add-on registers without it."""
import os
import threading
import traceback

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import runtime
from .root_motion import ENGINES, MODES

EXPECTED_ERRORS = (ValueError, OSError, RuntimeError, KeyError)  # vmdm's errors derive from these


def report_error(op, e, what):
    if not isinstance(e, EXPECTED_ERRORS):
        traceback.print_exc()  # a bug: keep the traceback on the console, still no dialog
    op.report({"ERROR"}, f"{what}: {e}")
    return {"CANCELLED"}


def _ensure_object_mode(context):
    if context.object is not None and context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")


def _armature_target(context):
    """The active armature (or the rig of the active mannequin), else a selected one, else None."""
    from .rig import rig_of

    candidates = [rig_of(o) for o in [context.active_object, *context.selected_objects] if o is not None]
    return next((o for o in candidates if o.type == "ARMATURE"), None)


class VMDM_OT_create_smpl_rig(bpy.types.Operator):
    """Add an SMPL armature (24 bones, T rest pose, Z up) at the world origin, with a mannequin
    and the ground plane as the panel's settings say"""
    bl_idname = "vmdm.create_smpl_rig"
    bl_label = "Create SMPL Rig"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import rig

        try:
            _ensure_object_mode(context)
            obj = rig.create_smpl_rig(**context.scene.vmdm.rig_options())
        except Exception as e:
            return report_error(self, e, "Create SMPL rig")
        self.report({"INFO"}, f"Created SMPL rig '{obj.name}'")
        return {"FINISHED"}


class VMDM_OT_add_mannequin(bpy.types.Operator):
    """Give the selected SMPL rigs a mannequin body (rigs that have one keep it)"""
    bl_idname = "vmdm.add_mannequin"
    bl_label = "Add Mannequin"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import mannequin, rig

        rigs = [o for o in {context.active_object, *context.selected_objects} if rig.is_smpl_rig(o)]
        if not rigs:
            self.report({"ERROR"}, "Add mannequin: select an SMPL rig")
            return {"CANCELLED"}
        made = []
        try:
            _ensure_object_mode(context)
            for r in rigs:
                if mannequin.find_mannequin(r) is None:
                    mannequin.create_mannequin(r)
                    made.append(r.name)
        except Exception as e:
            return report_error(self, e, "Add mannequin")
        self.report({"INFO"}, f"Mannequin added to {', '.join(made)}" if made else "The selected rigs have mannequins")
        return {"FINISHED"}


# --- Generate ----------------------------------------------------------------------------------

_DATA = ("objects", "collections", "actions", "armatures", "meshes", "curves", "cameras", "lights", "materials")


class SceneState:
    """What writing a sampling result may change, taken before ``_finish``.  ``restore()`` puts it
    back when ``_finish`` fails halfway (a new rig made and one of several motions baked, say):
    the data-blocks made since are removed; the objects' actions, the actions' fake users, the
    active object, the selection, the mode, the frame range, current frame and rate come back."""

    def __init__(self, context):
        scene = context.scene
        self.scene_name = scene.name
        self.ids = {attr: {i.as_pointer() for i in getattr(bpy.data, attr)} for attr in _DATA}
        self.frames = (scene.frame_start, scene.frame_end, scene.frame_current, scene.render.fps,
                       scene.render.fps_base)
        active = context.view_layer.objects.active
        self.active = active.name if active is not None else None
        self.mode = active.mode if active is not None else "OBJECT"
        self.selected = [o.name for o in context.selected_objects]
        self.actions = {o.name: (o.animation_data.action.name if o.animation_data.action else None)
                        for o in bpy.data.objects if o.animation_data is not None}
        self.fake_users = {a.name: a.use_fake_user for a in bpy.data.actions}

    def restore(self, context):
        if context.view_layer.objects.active is not None and context.view_layer.objects.active.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        for attr in _DATA:  # objects first: they use the rest
            collection = getattr(bpy.data, attr)
            for block in [i for i in collection if i.as_pointer() not in self.ids[attr]]:
                if attr == "objects":
                    collection.remove(block, do_unlink=True)
                else:
                    collection.remove(block)
        for obj in bpy.data.objects:
            if obj.name not in self.actions:
                if obj.animation_data is not None:
                    obj.animation_data_clear()
            elif obj.animation_data is not None:
                name = self.actions[obj.name]
                obj.animation_data.action = bpy.data.actions.get(name) if name else None
        for action in bpy.data.actions:
            if action.name in self.fake_users:
                action.use_fake_user = self.fake_users[action.name]
        scene = bpy.data.scenes.get(self.scene_name) or context.scene
        scene.frame_start, scene.frame_end = self.frames[0], self.frames[1]
        scene.frame_current = self.frames[2]
        scene.render.fps, scene.render.fps_base = self.frames[3], self.frames[4]
        view_layer = context.view_layer
        for obj in view_layer.objects:
            obj.select_set(obj.name in self.selected)
        view_layer.objects.active = view_layer.objects.get(self.active) if self.active else None
        active = view_layer.objects.active
        if active is not None and self.mode != "OBJECT" and active.mode != self.mode:
            bpy.ops.object.mode_set(mode=self.mode)


class SampleJob:
    """Sampling in a Python thread: vmdm releases the GIL inside, so Blender's UI keeps running.
    The thread never touches bpy; the main thread bakes the motions when it is done.

    ``request``: api.generate's keywords; or ``work``: any callable(progress=, cancel=) -> motions
    (a ControlTask's ``sample``).  ``unit``: what progress counts (steps, or windows)."""

    current = None  # the running job, for the panel (progress, Cancel button)

    def __init__(self, request=None, work=None, unit=None, what="sampling"):
        self.request, self.work, self.what = request, work, what
        self.token = runtime.cancel_token()  # vmdm's, or engine.py's (which stops the child process)
        steps = request.get("steps", 50) if request and request.get("sampler", "ddim") == "ddim" else 1000
        self.unit = unit or ("steps" if work is None else "windows")
        self.done, self.total = 0, max(1, steps if self.unit == "steps" else 1)
        self.motions, self.error, self.cancelled = None, None, False
        self.thread = threading.Thread(target=self._run, name="vmdm-sample", daemon=True)

    def _progress(self, done, total):
        self.done, self.total = done, total

    def _run(self):
        """The sampling itself: the thread's body, or run in place (``blender -b``, EXEC_DEFAULT)."""
        from . import api

        cancelled = runtime.cancelled_errors()
        try:
            if self.work is not None:
                self.motions = self.work(progress=self._progress, cancel=self.token)
            else:
                self.motions = api.generate(progress=self._progress, cancel=self.token, **self.request)
        except cancelled:
            self.cancelled = True
        except Exception as e:  # handed to the main thread, which reports it
            self.error = e

    @property
    def fraction(self):
        return min(1.0, self.done / self.total) if self.total else 0.0


def _sampling(settings):
    """The sampler settings of the panel, as keywords of api.generate and the control functions."""
    return dict(seed=settings.seed, sampler=settings.sampler, steps=settings.steps, guidance=settings.guidance,
                smooth=None if settings.smooth_auto else settings.smooth, precision=settings.precision,
                foot_lock=settings.foot_lock)


def _request(settings):
    """The sampling request from the scene settings; raises VmdmUnavailable / ValueError."""
    from . import api

    path = bpy.path.abspath(settings.model_path)
    meta = runtime.model_meta(path)  # a clear message now rather than from the worker thread
    frames = settings.frame_count(meta)
    labels = settings.labels()
    schedule = api.parse_schedule(settings.schedule, meta["fps"], frames or meta["window"], labels) \
        if settings.schedule.strip() else None
    return dict(model_path=path, labels=labels, num=settings.num, frames=frames, schedule=schedule,
                **_sampling(settings))


def frame_new_rigs(context, rigs):
    """Frame New Rig (view.py): the 3D views that do not show the new rigs are moved to; a failure
    there is printed and never fails the operator (the motion is baked by then)."""
    try:
        from . import view

        view.frame_new_rigs(context, rigs)
    except Exception:
        traceback.print_exc()


def _tag_redraw(context):
    """Redraws the sidebars (where the progress shows), not the whole 3D views."""
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()


class SamplingOperator:
    """What every sampling operator shares (a mixin before bpy.types.Operator): ``_prepare(context)``
    reads the scene and returns an unstarted SampleJob; the job samples, in a worker thread with a
    progress bar when invoked from the UI (Esc or the panel's Cancel stops it), in place under
    ``blender -b`` and from scripts (EXEC_DEFAULT); then ``_finish(context, job)`` writes the
    result.  Nothing in the scene changes before ``_finish``: a cancelled or failed job leaves it as
    it was; a ``_finish`` that fails halfway is rolled back (SceneState); and with 'UNDO' in
    bl_options one undo step takes the result away."""

    _what = "Sample"  # the reports' prefix
    _timer = None
    _job = None

    def _prepare(self, context):
        raise NotImplementedError

    def _finish(self, context, job):
        raise NotImplementedError

    def execute(self, context):
        """Synchronous: scripts, redo, and ``blender -b``."""
        if SampleJob.current is not None:
            self.report({"WARNING"}, "vMDM is already generating (Esc cancels it)")
            return {"CANCELLED"}
        try:
            job = self._prepare(context)
        except Exception as e:
            return report_error(self, e, self._what)
        SampleJob.current = job
        try:
            job._run()
        finally:
            SampleJob.current = None
        return self._conclude(context, job)

    def _conclude(self, context, job):
        if job.cancelled:
            self.report({"WARNING"}, f"{self._what}: cancelled")
            return {"CANCELLED"}
        if job.error is not None:
            return report_error(self, job.error, self._what)
        state = SceneState(context)
        try:
            return self._finish(context, job)
        except Exception as e:
            try:  # a failed result leaves the scene as it was: nothing half-baked stays behind
                state.restore(context)
            except Exception:
                traceback.print_exc()
            return report_error(self, e, self._what)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        if SampleJob.current is not None:
            self.report({"WARNING"}, "vMDM is already generating (Esc cancels it)")
            return {"CANCELLED"}
        try:
            self._job = self._prepare(context)
        except Exception as e:
            return report_error(self, e, self._what)
        SampleJob.current = self._job
        self._job.thread.start()
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _stop(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        SampleJob.current = None
        _tag_redraw(context)

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.token.cancel()  # the worker stops at its next step and raises SamplingCancelled
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}  # the UI stays usable while sampling
        if job.thread.is_alive():
            context.window_manager.progress_update(int(1000 * job.fraction))
            context.workspace.status_text_set(f"vMDM: {job.what} {job.done}/{job.total} {job.unit} (Esc to cancel)")
            _tag_redraw(context)
            return {"RUNNING_MODAL"}
        self._stop(context)
        return self._conclude(context, job)

    def cancel(self, context):  # Blender ends the modal operator (file load, window closed)
        if self._job is not None:
            self._job.token.cancel()
            self._job.thread.join()
            self._stop(context)


class VMDM_OT_generate_motion(SamplingOperator, bpy.types.Operator):
    """Generate motions with the vMDM model and bake each onto the selected SMPL rig (or a new
    one) as its own Action.  Esc cancels"""
    bl_idname = "vmdm.generate_motion"
    bl_label = "Generate Motion"
    bl_options = {"REGISTER", "UNDO"}

    loop: BoolProperty(name="Loop", default=False, options={"SKIP_SAVE"},
                       description="Make cyclic motions (as the panel's Loop, which also turns it on)")

    _what = "Generate motion"
    _rig_name = ""

    def _prepare(self, context):
        from . import rig

        settings = context.scene.vmdm
        request = _request(settings)
        if self.loop or settings.loop:
            request.update(loop=True, travelling=settings.loop_travel == "TRAVELLING")
        target = rig.find_smpl_rig(context)
        self._rig_name = target.name if target else ""
        meta = runtime.model_meta(request["model_path"])
        long = request["schedule"] or request["frames"] > meta["window"]
        return SampleJob(request, unit="windows" if long and not request.get("loop") else "steps")

    def _finish(self, context, job):
        from . import bake, rig

        _ensure_object_mode(context)
        settings = context.scene.vmdm
        target = bpy.data.objects.get(self._rig_name) if self._rig_name else None
        if len(job.motions) > 1 and settings.takes_layout == "SIDE_BY_SIDE":
            return self._lay_out_takes(context, job.motions, target if rig.is_smpl_rig(target) else None)
        new_rig = target is None or not rig.is_smpl_rig(target)
        if new_rig:
            target = rig.create_smpl_rig(**settings.rig_options())
        actions = [bake.bake(m, target) for m in job.motions]
        target.animation_data.action = actions[0]
        if new_rig:
            frame_new_rigs(context, [target])
        names = ", ".join(a.name for a in actions)
        self.report({"INFO"}, f"Baked {len(actions)} motion(s) onto '{target.name}': {names}")
        return {"FINISHED"}

    def _lay_out_takes(self, context, motions, target):
        """Each take on its own rig, in a row along X (beside the selected SMPL rig, which becomes
        the panel's Keep Onto target when that is empty)."""
        from mathutils import Vector

        from . import takes

        settings = context.scene.vmdm
        spacing = settings.take_spacing
        origin = (0.0, 0.0, 0.0)
        if target is not None:
            origin = tuple(target.matrix_world.translation + Vector((spacing, 0.0, 0.0)))
            if settings.take_target is None:
                settings.take_target = target
        rigs = takes.lay_out(motions, origin, spacing, settings.rig_options())
        frame_new_rigs(context, rigs)
        self.report({"INFO"}, f"Laid out {len(rigs)} takes ({', '.join(r.name for r in rigs)}): select one and "
                              f"press Keep This Take")
        return {"FINISHED"}


class VMDM_OT_keep_take(bpy.types.Operator):
    """Keep the selected take: bake it onto the panel's Keep Onto armature (an SMPL rig, or your own
    rig through the Bone Map), or keep its own rig when that is empty, and remove the other takes"""
    bl_idname = "vmdm.keep_take"
    bl_label = "Keep This Take"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import takes

        settings = context.scene.vmdm
        try:
            chosen = next((takes.take_of(o) for o in [context.active_object, *context.selected_objects]
                           if takes.take_of(o) is not None), None)
            if chosen is None:
                raise ValueError("select one of the takes (the rigs Generate lays out with Variations > 1)")
            _ensure_object_mode(context)
            target = settings.take_target
            bone_map = settings.bone_map
            kept, action = takes.keep_take(
                chosen, target, bpy.path.abspath(bone_map) if bone_map.endswith(".json") else bone_map,
                twist=settings.retarget_twist)
        except Exception as e:
            return report_error(self, e, "Keep this take")
        self.report({"INFO"}, f"Kept '{action.name}' on '{kept.name}'; the other takes are removed")
        return {"FINISHED"}


class ControlOperator(SamplingOperator):
    """A control operation of api.py (``_make_task(...)`` -> ControlTask) baked onto the selected
    SMPL rig as a new Action; the rig's previous action keeps its keys."""

    _rig_name = ""
    _task = None
    _done = "Baked"
    _needs_rig = "select the SMPL rig"

    def _make_task(self, context, settings, model_path, rig):
        raise NotImplementedError

    def _target(self, context):
        from . import rig

        target = rig.find_smpl_rig(context)
        if target is None:
            raise ValueError(self._needs_rig)
        return target

    def _prepare(self, context):
        settings = context.scene.vmdm
        model_path = bpy.path.abspath(settings.model_path)
        runtime.model_meta(model_path)
        target = self._target(context)
        self._rig_name = target.name if target else ""
        self._task = self._make_task(context, settings, model_path, target)
        return SampleJob(work=self._task.sample, unit="windows", what=self._what.lower())

    def _finish(self, context, job):
        from . import rig

        target = bpy.data.objects.get(self._rig_name) if self._rig_name else None
        if self._rig_name and not rig.is_smpl_rig(target):  # deleted or changed while sampling
            raise ValueError(f"the SMPL rig '{self._rig_name}' is gone")
        new_rig = target is None
        if new_rig:  # a new rig (pose mode, where poses are keyed, stays otherwise)
            _ensure_object_mode(context)
            target = rig.create_smpl_rig(**context.scene.vmdm.rig_options())
        action = self._task.bake(job.motions, target)
        if new_rig:
            frame_new_rigs(context, [target])
        self.report({"INFO"}, f"{self._done} '{action.name}' onto '{target.name}' "
                              f"(frames {int(action.frame_range[0])}-{int(action.frame_range[1])})")
        return {"FINISHED"}


class VMDM_OT_inbetween_keys(ControlOperator, bpy.types.Operator):
    """Fill the frames between the poses keyed on the SMPL rig with motion that passes through
    them (a new Action from the first key to the last; the keyed action stays).  Esc cancels"""
    bl_idname = "vmdm.inbetween_keys"
    bl_label = "In-between Keyed Poses"
    bl_options = {"REGISTER", "UNDO"}

    _what = "In-between keyed poses"
    _done = "In-betweened"
    _needs_rig = "select the SMPL rig whose poses you keyed"

    def _make_task(self, context, settings, model_path, rig):
        from . import api

        return api.inbetween_task(rig, model_path, settings.labels(), scene=context.scene, **_sampling(settings))


class VMDM_OT_follow_path(ControlOperator, bpy.types.Operator):
    """Generate a motion of the panel's length whose root follows the selected Curve (evaluated,
    world space, at constant speed from its first point to its last), baked onto the selected SMPL
    rig or a new one.  Esc cancels"""
    bl_idname = "vmdm.follow_path"
    bl_label = "Follow Path"
    bl_options = {"REGISTER", "UNDO"}

    _what = "Follow path"
    _done = "Baked"

    def _target(self, context):
        from . import rig

        return rig.find_smpl_rig(context)  # None: a new rig at the origin

    def _make_task(self, context, settings, model_path, rig):
        from . import api

        candidates = [context.active_object, *context.selected_objects]
        curve = next((o for o in candidates if o is not None and o.type == "CURVE"), None)
        if curve is None:
            raise ValueError("select a Curve object (the path to follow)")
        frames = settings.frame_count(runtime.model_meta(model_path))
        return api.follow_path_task(curve, rig, model_path, settings.labels(), frames, **_sampling(settings))


class VMDM_OT_regenerate_upper_body(ControlOperator, bpy.types.Operator):
    """Keep the legs and root of the SMPL rig's action and regenerate the rest of the body with
    the panel's labels (a new Action on the same frames).  Esc cancels"""
    bl_idname = "vmdm.regenerate_upper_body"
    bl_label = "Regenerate Upper Body"
    bl_options = {"REGISTER", "UNDO"}

    _what = "Regenerate upper body"
    _done = "Regenerated"
    _needs_rig = "select the SMPL rig whose action is to be edited"

    def _make_task(self, context, settings, model_path, rig):
        from . import api

        return api.regenerate_task(rig, model_path, settings.labels(), keep="legs", scene=context.scene,
                                   **_sampling(settings))


class VMDM_OT_cancel_generation(bpy.types.Operator):
    """Stop the running generation"""
    bl_idname = "vmdm.cancel_generation"
    bl_label = "Cancel"

    def execute(self, context):
        if SampleJob.current is None:
            self.report({"WARNING"}, "Nothing is being generated")
            return {"CANCELLED"}
        SampleJob.current.token.cancel()
        return {"FINISHED"}


class VMDM_OT_reload_model(bpy.types.Operator):
    """Read the model file again, whole (after training wrote a new checkpoint), and retry importing vmdm"""
    bl_idname = "vmdm.reload_model"
    bl_label = "Reload Model"

    def execute(self, context):
        runtime.clear_caches()
        ok, msg = runtime.vmdm_status()
        if not ok:
            self.report({"ERROR"}, msg)
            return {"CANCELLED"}
        path = bpy.path.abspath(context.scene.vmdm.model_path)
        try:
            # every weight, not just the meta data the panel reads: a checkpoint corrupt past its
            # header fails its checksum here rather than at the next Generate
            runtime.verify_model(path)  # in Blender, or by the engine's process (vmdm info)
        except Exception as e:
            return report_error(self, e, "Reload model")
        self.report({"INFO"}, f"Loaded '{path}'")
        return {"FINISHED"}


# --- Import / retarget / export ----------------------------------------------------------------

RETARGET_PRESETS = [
    ("bandai-namco", "Bandai-Namco", "Bandai-Namco Research Motion dataset BVH"),
    ("100style", "100STYLE", "100STYLE BVH"),
    ("cmu", "CMU", "CMU mocap (BVH conversions, or ASF/AMC with the .asf file)"),
    ("mixamo", "Mixamo", "Mixamo-named BVH"),
    ("smpl", "vMDM (SMPL)", "A BVH that vMDM wrote (SMPL-24 joint names: pelvis, left_hip, ...)"),
    ("generic", "Generic", "Common joint names (Hips, LeftUpLeg, ...)"),
    ("FILE", "Preset File", "A retarget preset .json (see presets/retarget)"),
]


class VMDM_OT_import_bvh_retargeted(bpy.types.Operator, ImportHelper):
    """Import a BVH (or CMU AMC) clip retargeted onto the SMPL rig by vMDM's retargeter"""
    bl_idname = "vmdm.import_bvh_retargeted"
    bl_label = "Import BVH (retargeted)"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh;*.amc", options={"HIDDEN"})
    preset: EnumProperty(name="Preset", items=RETARGET_PRESETS, default="bandai-namco",
                         description="How the file's joints map onto SMPL")
    preset_file: StringProperty(name="Preset File", subtype="FILE_PATH", description="With Preset = Preset File")
    asf_file: StringProperty(name="ASF File", subtype="FILE_PATH", description="The skeleton of an .amc file")

    def execute(self, context):
        from . import bake, rig

        vmdm_preset = bpy.path.abspath(self.preset_file) if self.preset == "FILE" else self.preset
        if self.preset == "FILE" and not os.path.isfile(vmdm_preset):
            self.report({"ERROR"}, f"Import BVH: preset file not found: '{self.preset_file}'")
            return {"CANCELLED"}
        path = bpy.path.abspath(self.filepath)
        asf = bpy.path.abspath(self.asf_file) if self.asf_file else None
        try:
            vmdm = runtime.get_vmdm()
            if not os.path.isfile(path):
                raise FileNotFoundError(f"no such file: '{path}'")
            motion = vmdm.retarget(path, vmdm_preset, asf=asf)
            _ensure_object_mode(context)
            target = rig.find_smpl_rig(context) or rig.create_smpl_rig(**context.scene.vmdm.rig_options())
            name = bake.action_name(prefix=os.path.splitext(os.path.basename(path))[0])
            action = bake.bake(motion, target, name=name)
        except Exception as e:
            return report_error(self, e, "Import BVH")
        self.report({"INFO"}, f"Imported '{os.path.basename(path)}' onto '{target.name}' as '{action.name}' "
                              f"({motion.num_frames} frames at {motion.fps:g} fps)")
        return {"FINISHED"}


class VMDM_OT_retarget_to_rig(bpy.types.Operator):
    """Transfer the SMPL rig's action onto the active armature by matching bone directions.
    Select the SMPL rig and your armature, yours active (or set the SMPL rig in the panel)"""
    bl_idname = "vmdm.retarget_to_rig"
    bl_label = "Retarget to Rig"
    bl_options = {"REGISTER", "UNDO"}

    bone_map: StringProperty(name="Bone Map", default="",
                             description="Preset name or .json file; empty: the panel's choice")

    def execute(self, context):
        from . import retarget_rig, rig

        settings = context.scene.vmdm
        try:
            target = context.active_object
            if target is None or target.type != "ARMATURE" or rig.is_smpl_rig(target):
                target = next((o for o in context.selected_objects
                               if o.type == "ARMATURE" and not rig.is_smpl_rig(o)), None)
            if target is None:
                raise ValueError("select your armature (the target) as the active object")
            source = settings.retarget_source if rig.is_smpl_rig(settings.retarget_source) else None
            selected = [rig.rig_of(o) for o in context.selected_objects]
            source = source or next((o for o in selected if rig.is_smpl_rig(o) and o != target), None)
            if source is None:
                raise ValueError("select the SMPL rig too, or set 'SMPL Rig' in the panel")
            _ensure_object_mode(context)
            bone_map = self.bone_map or settings.bone_map
            action, info = retarget_rig.retarget_to_rig(
                source, target, bpy.path.abspath(bone_map) if bone_map.endswith(".json") else bone_map,
                twist=settings.retarget_twist, plant_feet_on=settings.retarget_plant_feet)
        except Exception as e:
            return report_error(self, e, "Retarget to rig")
        from . import bone_automap

        missing = f"; not in the rig: {', '.join(info['missing'])}" if info["missing"] else ""
        auto = f"; {bone_automap.describe(info['auto'])}" if "auto" in info else ""
        planted = (f"; feet planted on {'/'.join(str(n) for n in info['planted'].values())} frames"
                   if info["planted"] else "")
        self.report({"INFO"}, f"Retargeted onto '{target.name}' as '{action.name}' with the {info['map']} map "
                              f"({len(info['mapped'])} joints{missing}{auto}{planted})")
        return {"FINISHED"}


def _target_armature(context):
    """The active armature that is not an SMPL rig, else a selected one, else None."""
    from . import rig

    for obj in [context.active_object, *context.selected_objects]:
        if obj is not None and obj.type == "ARMATURE" and not rig.is_smpl_rig(obj):
            return obj
    return None


class VMDM_OT_auto_bone_map(bpy.types.Operator):
    """Find which bones of the active armature are SMPL's joints from the bone names and the chains
    from the hips, and report what was matched and what was not"""
    bl_idname = "vmdm.auto_bone_map"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER"}

    def execute(self, context):
        from . import bone_automap

        try:
            target = _target_armature(context)
            if target is None:
                raise ValueError("select your armature (not an SMPL rig) as the active object")
            report = bone_automap.auto_bone_map(target)
        except Exception as e:
            return report_error(self, e, "Detect bone map")
        matched = ", ".join(f"{j}={b}" for j, b in report["matched"])
        level = {"INFO"} if not report["unmatched_joints"] else {"WARNING"}
        self.report(level, f"'{target.name}': {bone_automap.describe(report)}. Matched: {matched or 'nothing'}")
        return {"FINISHED"}


class VMDM_OT_save_bone_map(bpy.types.Operator):
    """Save the automatic bone map of the active armature as a preset of your own (user presets
    folder); it is then in the Bone Map list"""
    bl_idname = "vmdm.save_bone_map"
    bl_label = "Save Bone Map as Preset"
    bl_options = {"REGISTER"}

    name: StringProperty(name="Preset Name", default="", description="The preset's name (empty: the armature's)")

    def invoke(self, context, event):
        target = _target_armature(context)
        if target is not None and not self.name:
            self.name = target.name
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from . import bone_automap, retarget_rig

        try:
            target = _target_armature(context)
            if target is None:
                raise ValueError("select your armature (not an SMPL rig) as the active object")
            report = bone_automap.auto_bone_map(target)
            if "pelvis" not in report["bones"]:
                raise ValueError(f"'{target.name}': {bone_automap.describe(report)}; nothing to save")
            path = retarget_rig.save_bone_map(report["bones"], self.name or target.name,
                                              f"Automatic map of '{target.name}'")
        except Exception as e:
            return report_error(self, e, "Save bone map")
        self.report({"INFO"}, f"Saved {len(report['bones'])} joints to {path}")
        return {"FINISHED"}


class ExportOperator(ExportHelper):
    """What the export operators share: write to self.filepath, report the file or the error."""
    _what = "Export"  # the error reports' prefix

    def _write(self, context, path):
        raise NotImplementedError

    def execute(self, context):
        try:
            self._write(context, bpy.path.abspath(self.filepath))
        except Exception as e:
            return report_error(self, e, self._what)
        self.report({"INFO"}, f"Wrote {self.filepath}")
        return {"FINISHED"}


class VMDM_OT_export_fbx(ExportOperator, bpy.types.Operator):
    """Export the active armature and its action as FBX (settings that other tools read back)"""
    bl_idname = "vmdm.export_fbx"
    bl_label = "Export FBX"
    _what = "Export FBX"

    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={"HIDDEN"})
    include_mannequin: BoolProperty(name="Include Mannequin", default=False,
                                    description="Also write the rig's mannequin, as a mesh skinned to the armature")
    root_motion: EnumProperty(name="Root Motion", items=[("SCENE", "Panel's Setting", "As the Export panel says")]
                              + MODES, default="SCENE", description="How the file carries the travel")
    engine: EnumProperty(name="Engine", items=[("SCENE", "Panel's Setting", "As the Export panel says")] + ENGINES,
                         default="SCENE", description="The file's axes and units")

    def _write(self, context, path):
        from . import export

        target = _armature_target(context)
        if target is None:
            raise ValueError("select the armature to export")
        _ensure_object_mode(context)
        settings = context.scene.vmdm
        mode = settings.root_motion if self.root_motion == "SCENE" else self.root_motion
        engine = settings.engine if self.engine == "SCENE" else self.engine
        export.export_fbx(path, target, mannequin=self.include_mannequin, root_motion=mode, engine=engine)


class VMDM_OT_export_blend(ExportOperator, bpy.types.Operator):
    """Save a copy of this file (the open file keeps its name)"""
    bl_idname = "vmdm.export_blend"
    bl_label = "Save .blend Copy"
    _what = "Save .blend"

    filename_ext = ".blend"
    filter_glob: StringProperty(default="*.blend", options={"HIDDEN"})
    include_mannequin: BoolProperty(name="Include Mannequins", default=True,
                                    description="Keep the rigs' mannequins in the copy (off: the rigs alone)")

    def _write(self, context, path):
        from . import export

        _ensure_object_mode(context)
        export.save_blend(path, mannequin=self.include_mannequin)


classes = (
    VMDM_OT_create_smpl_rig,
    VMDM_OT_add_mannequin,
    VMDM_OT_generate_motion,
    VMDM_OT_keep_take,
    VMDM_OT_inbetween_keys,
    VMDM_OT_follow_path,
    VMDM_OT_regenerate_upper_body,
    VMDM_OT_cancel_generation,
    VMDM_OT_reload_model,
    VMDM_OT_import_bvh_retargeted,
    VMDM_OT_retarget_to_rig,
    VMDM_OT_auto_bone_map,
    VMDM_OT_save_bone_map,
    VMDM_OT_export_fbx,
    VMDM_OT_export_blend,
)
