"""What the Blender test scripts share. They run as `blender -b --python SCRIPT -- ARGS` in Debian's
Blender, or as `python SCRIPT -- ARGS` with PyPI's bpy (Blender as a Python module, 4.5 and 5.0;
tests/python/conftest.py: Blender), so they import bpy before Blender's own modules (addon_utils)
and read their arguments after "--".  Blender puts nothing on sys.path, so each starts with

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support

Headless scripts (addon_operators, addon_control, addon_reliability): `results` is the script's
checks, {key: {"ok": bool, ...}}, filled by expect_error / expect_ok and by the script itself and
written with write_results; call / call_traced run an operator; select, cancelling, undo_step,
fcurves and draw_panels are the scene-side helpers. Scripts with a window (addon_modal_ui,
addon_control_modal, under Xvfb): ModalHarness.
"""
import contextlib
import io
import json
import sys
import threading
import time
import traceback

import bpy

results = {}


def write_results(out_path):
    """Writes `results` as JSON to out_path (the pytest side reads it) and prints one line a check."""
    json.dump(results, open(out_path, "w"), indent=1)
    for k, r in results.items():
        print(f"{'ok  ' if r['ok'] else 'FAIL'} {k}: {r.get('message') or ''}")


def fcurves(action):
    """Every F-curve of ``action``, through the add-on's compat module (Blender 5.0 has no
    Action.fcurves; 4.4+ keeps them in the slots' channelbags)."""
    from vmdm_blender import compat

    return compat.all_fcurves(action)


def select(active, *others):
    """Makes `active` the active object and it and `others` (None: nothing) the selection."""
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in (active,) + others:
        if o is not None:
            o.select_set(True)
    bpy.context.view_layer.objects.active = active


def call(name, *args, **kw):
    """bpy.ops.vmdm.<name>: ('FINISHED'|'CANCELLED'|..., None) or ('ERROR', message) (an ERROR
    report: bpy.ops raises RuntimeError('Error: ...'))."""
    try:
        return sorted(getattr(bpy.ops.vmdm, name)(*args, **kw))[0], None
    except RuntimeError as e:
        return "ERROR", str(e)


def call_traced(name, *args, **kw):
    """As call, and whether a traceback was printed: (status, message or '', traceback?)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status, msg = call(name, *args, **kw)
    sys.stderr.write(err.getvalue())
    msg = msg or ""
    return status, msg, "Traceback" in err.getvalue() or "Traceback" in msg


def diff(a, b):
    """The entries of two snapshots (dicts) that differ: {key: [a's, b's]}."""
    return {k: [a[k], b[k]] for k in a if a[k] != b[k]}


def expect_error(key, name, fragment, *args, snapshot=None, **kw):
    """results[key]: the operator reports an ERROR naming `fragment` (case-insensitive), without a
    traceback. With `snapshot` (a function returning what the operator may change, as a dict) the
    console is watched for tracebacks too, and nothing may have changed."""
    if snapshot is None:
        status, msg = call(name, *args, **kw)
        results[key] = dict(ok=status == "ERROR" and fragment.lower() in msg.lower() and "Traceback" not in msg,
                            status=status, message=msg)
        return
    before = snapshot()
    status, msg, tb = call_traced(name, *args, **kw)
    changed = diff(before, snapshot())
    results[key] = dict(ok=status == "ERROR" and fragment.lower() in msg.lower() and not tb and not changed,
                        status=status, message=msg, traceback=tb, changed=changed)


def expect_ok(key, name, *args, **kw):
    """results[key]: the operator finishes."""
    status, msg = call(name, *args, **kw)
    results[key] = dict(ok=status == "FINISHED", status=status, message=msg)


@contextlib.contextmanager
def cancelling():
    """Within it, a sampling job is cancelled at each progress report, as Esc cancels the modal run
    (headless Blender runs the operators in place, with no modal loop). Yields the list of the
    (done, total) reports seen."""
    from vmdm_blender import operators

    report = operators.SampleJob._progress
    seen = []

    def cancel(job, done, total):
        report(job, done, total)
        seen.append((done, total))
        job.token.cancel()

    operators.SampleJob._progress = cancel
    try:
        yield seen
    finally:
        operators.SampleJob._progress = report


def undo_step(name, snapshot):
    """Runs bpy.ops.vmdm.<name> as a button click does (with an undo step), then one undo.
    Returns (status, message, snapshot before, after the run, after the undo)."""
    before = snapshot()
    bpy.ops.ed.undo_push(message=f"before {name}")
    status, msg = call(name, "EXEC_DEFAULT", True)  # undo=True
    made = snapshot()
    bpy.ops.ed.undo()
    return status, msg, before, made, snapshot()


# --- the panels' draw code, against a layout stand-in (headless Blender cannot draw a panel) ------

ICONS = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


class CheckingLayout:
    """A UILayout stand-in that asserts every property, operator and icon it is given exists and
    logs ("label", text), ("prop", name), ("operator", idname)."""

    def __init__(self, log):
        self.log = log
        self.enabled, self.scale_y = True, 1.0

    def _icon(self, kw):
        assert kw.get("icon", "NONE") in ICONS, kw["icon"]

    def row(self, **kw):
        return CheckingLayout(self.log)

    column = box = split = row

    def label(self, text="", **kw):
        self._icon(kw)
        self.log.append(("label", text))

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, name
        self._icon(kw)
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        module, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), name), idname
        self._icon(kw)
        self.log.append(("operator", idname))


def draw_panels(context):
    """Every add-on panel's draw() against a CheckingLayout: the log (raises AssertionError on a bad call)."""
    from vmdm_blender import panel

    log = []
    for cls in panel.classes:
        cls.draw(type("Panel", (), {"layout": CheckingLayout(log)})(), context)  # draw() only needs .layout
    return log


# --- modal runs in Blender with a window -----------------------------------------------------------

class ModalHarness:
    """Drives a modal operator the way its button does, in Blender with a window (under Xvfb):
    `step()` (start it with run(step)) is called by a timer on the main thread between events, as the
    UI runs, and returns the seconds to the next call or None when finished; `state` (phase "start"
    first) and `result` are the script's; finish(**kw) writes the result and quits Blender.

    The sampling worker waits at its first progress report with done >= gate_from: in phase
    `gated_phase` until the main thread has ticked meanwhile (the script sets `ui_ran`), in any other
    phase until the job is cancelled (Esc reached the operator). So the test holds on a fast machine
    too, where the sampling could end before the UI's first tick; a UI blocked by the worker leaves
    the gate shut, the wait times out and the test fails."""

    def __init__(self, out_path, gated_phase, timeout_s, gate_from=0, **state):
        from vmdm_blender import operators

        self.out_path, self.gated_phase, self.timeout_s, self.gate_from = out_path, gated_phase, timeout_s, gate_from
        self.state = {"phase": "start", **state, "t0": time.time()}
        self.result = {}
        self.ui_ran = threading.Event()
        self._report = operators.SampleJob._progress
        self._step = None

        def gated_progress(job, done, total):  # a plain function: SampleJob calls it as its method
            self._gate(job, done, total)

        operators.SampleJob._progress = gated_progress

    def _gate(self, job, done, total):
        self._report(job, done, total)
        if done >= self.gate_from and not getattr(job, "gate_passed", False):
            job.gate_passed = True
            if self.state["phase"] == self.gated_phase:
                job.gate_ok = self.ui_ran.wait(60)
            else:
                deadline = time.time() + 60
                while not job.token.cancelled and time.time() < deadline:
                    time.sleep(0.01)

    def finish(self, **kw):
        self.result.update(kw)
        json.dump(self.result, open(self.out_path, "w"), indent=1)
        bpy.ops.wm.quit_blender()

    def _tick(self):
        try:
            if time.time() - self.state["t0"] > self.timeout_s:
                self.finish(ok=False, error=f"timeout in phase {self.state['phase']}")
                return None
            return self._step()
        except Exception:
            self.finish(ok=False, error=traceback.format_exc())
            return None

    def run(self, step):
        self._step = step
        bpy.app.timers.register(self._tick, first_interval=1.0)


def view3d_override():
    """temp_override arguments for the first window's 3D view (where the panel's buttons are)."""
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == "VIEW_3D")
    return dict(window=win, screen=win.screen, area=area, region=next(r for r in area.regions if r.type == "WINDOW"))


def press_esc():
    """Esc as the user presses it: an event through the window manager, read by the operator's modal()."""
    window = bpy.context.window_manager.windows[0]
    window.event_simulate(type="ESC", value="PRESS")
    window.event_simulate(type="ESC", value="RELEASE")
