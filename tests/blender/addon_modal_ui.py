"""Blender side of test_addon.py::test_generate_modal_in_ui: Blender with a window (under Xvfb),
the Generate button's way in (INVOKE_DEFAULT): the modal operator samples in a thread while the UI
keeps handling events, shows progress, and bakes when done; a second run is cancelled with Esc.

Usage: blender --factory-startup --enable-event-simulate --python addon_modal_ui.py -- MODEL OUT.json
(--enable-event-simulate lets the script press Esc; Blender then ignores real input.)
"""
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import ModalHarness, press_esc, view3d_override  # noqa: E402
from vmdm_blender import operators, rig as rigmod  # noqa: E402

model, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
vmdm_blender.register()
# The worker waits at its first progress report with done > 0 until the main thread has shown that
# it runs meanwhile (first job, phase "sampling") or until Esc reached the operator (second job):
# the test then holds on a fast machine too, where 300 tiny-model steps end before the UI's first tick.
harness = ModalHarness(out_path, gated_phase="sampling", timeout_s=120, gate_from=1, ticks_while_sampling=0,
                       max_fraction=0.0)
state, result, ui_ran, finish = harness.state, harness.result, harness.ui_ran, harness.finish


def step():
    """Run by a timer on Blender's main thread between events, as the UI runs."""
    s = state
    scene = bpy.context.scene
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
            press_esc()
            s["esc"], s["fraction_at_esc"] = True, job.fraction
            return 0.05
        if job is not None:
            return 0.05
        finish(ok=True, actions_after_cancel=sorted(bpy.data.actions.keys()), seconds_to_cancel=time.time() - s["t1"],
               fraction_at_esc=s.get("fraction_at_esc"))
        return None
    return None


harness.run(step)
