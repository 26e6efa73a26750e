"""Blender side of test_addon.py::test_generate_modal_in_ui: Blender with a window (under Xvfb),
the Generate button's way in (INVOKE_DEFAULT): the modal operator samples in a thread while the UI
keeps handling events, shows progress, and bakes when done; a second run is cancelled with Esc.

Usage: blender --factory-startup --enable-event-simulate --python addon_modal_ui.py -- MODEL OUT.json
(--enable-event-simulate lets the script press Esc; Blender then ignores real input.)
"""
import json
import sys
import threading
import time
import traceback

import bpy

import vmdm_blender
from vmdm_blender import operators, rig as rigmod

model, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
vmdm_blender.register()
state = {"phase": "start", "ticks_while_sampling": 0, "max_fraction": 0.0, "t0": time.time()}
result = {}

# The worker waits at its first progress report until the main thread has shown that it runs
# meanwhile (first job) or until Esc reached the operator (second job): the test then holds on a
# fast machine too, where 300 tiny-model steps end before the UI's first tick.  A UI blocked by the
# worker would leave the gate shut: the wait times out and the test fails.
ui_ran = threading.Event()
_report_progress = operators.SampleJob._progress


def gated_progress(job, done, total):
    _report_progress(job, done, total)
    if done > 0 and not getattr(job, "gate_passed", False):
        job.gate_passed = True
        if state["phase"] == "sampling":
            job.gate_ok = ui_ran.wait(60)
        else:
            deadline = time.time() + 60
            while not job.token.cancelled and time.time() < deadline:
                time.sleep(0.01)


operators.SampleJob._progress = gated_progress


def view3d_override():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == "VIEW_3D")
    return dict(window=win, screen=win.screen, area=area, region=next(r for r in area.regions if r.type == "WINDOW"))


def finish(**kw):
    result.update(kw)
    json.dump(result, open(out_path, "w"), indent=1)
    bpy.ops.wm.quit_blender()


def tick():
    try:
        return step()
    except Exception:
        finish(ok=False, error=traceback.format_exc())
        return None


def step():
    """Run by a timer on Blender's main thread between events, as the UI runs."""
    s = state
    scene = bpy.context.scene
    if time.time() - s["t0"] > 120:
        finish(ok=False, error=f"timeout in phase {s['phase']}")
        return None
    if s["phase"] == "start":
        scene.vmdm.model_path = model
        scene.vmdm.num, scene.vmdm.steps = 2, 300  # long enough to watch the UI run meanwhile
        with bpy.context.temp_override(**view3d_override()):
            r = bpy.ops.vmdm.generate_motion("INVOKE_DEFAULT")
        result["invoke"] = sorted(r)
        s["phase"] = "sampling"
        return 0.01
    job = operators.SampleJob.current
    if s["phase"] == "sampling":
        if job is not None:
            s["ticks_while_sampling"] += 1  # the main thread runs while the worker samples
            s["max_fraction"] = max(s["max_fraction"], job.fraction)
            if s["ticks_while_sampling"] >= 3 and job.fraction > 0:
                ui_ran.set()
            return 0.05
        rig = rigmod.find_smpl_rig(bpy.context) or next((o for o in scene.objects if rigmod.is_smpl_rig(o)), None)
        result.update(actions_after_first=sorted(bpy.data.actions.keys()), rig=rig.name if rig else None,
                      ticks_while_sampling=s["ticks_while_sampling"], max_fraction=s["max_fraction"],
                      ui_ran_while_sampling=ui_ran.is_set())
        scene.vmdm.num, scene.vmdm.steps, scene.vmdm.seed = 3, 1000, 50
        with bpy.context.temp_override(**view3d_override()):
            bpy.ops.vmdm.generate_motion("INVOKE_DEFAULT")
        s["phase"], s["t1"] = "cancel", time.time()
        return 0.2
    if s["phase"] == "cancel":
        if job is not None and job.done > 0 and not s.get("esc"):
            # Esc as the user presses it: an event through the window manager, read by modal().
            window = bpy.context.window_manager.windows[0]
            window.event_simulate(type="ESC", value="PRESS")
            window.event_simulate(type="ESC", value="RELEASE")
            s["esc"], s["fraction_at_esc"] = True, job.fraction
            return 0.05
        if job is not None:
            return 0.05
        finish(ok=True, actions_after_cancel=sorted(bpy.data.actions.keys()), seconds_to_cancel=time.time() - s["t1"],
               fraction_at_esc=s.get("fraction_at_esc"))
        return None
    return None


bpy.app.timers.register(tick, first_interval=1.0)
