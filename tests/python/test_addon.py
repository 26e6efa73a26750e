"""The Blender add-on (addon/vmdm_blender), tested inside headless Blender (tests/blender/addon_*.py).

A tiny model is trained here once per session (`vmdm prepare` + `vmdm train --preset tiny`, about
10 s): its motions are poor, which does not matter for baking, FBX, operators or timing.
Measured numbers are printed (run pytest with -s to see them) for the project's notes.
"""
import json
import os
import pathlib
import subprocess
import time

import pytest

from conftest import BUILD_PY, ROOT, run_blender

BLENDER_TESTS = ROOT / "tests" / "blender"
CLIP = "dataset-1_walk-left_happy_001.bvh"  # 149 frames at 30 fps, sideways steps and arm swings
ENGINES = ["blender", "process"]  # VMDM_ENGINE: in Blender's Python, or `vmdm sample` as a child process (engine.py)


@pytest.fixture(scope="session")
def bandai(shared_dir):
    d = shared_dir / "data" / "bandai-namco" / "dataset-1"
    if not (d / "data" / CLIP).is_file():
        pytest.skip(f"SKIPPED: {d / 'data' / CLIP} not found")
    return d


@pytest.fixture(scope="session")
def clip(bandai):
    return bandai / "data" / CLIP


def test_bake_matches_fk_and_survives_fbx(any_blender, tiny_model, clip, tmp_path):
    out = tmp_path / "fk.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_bake_fk.py", tiny_model, clip, out, tmp_path)
    results = json.loads(out.read_text())
    assert len(results) == 3
    for r in results:
        print(f"bake vs vmdm.fk, {r['action']} ({r['frames']} frames): max bone-head error {r['err_blender'] * 1e3:.4f} mm "
              f"evaluated by Blender, {r['err_fbx'] * 1e3:.4f} mm after FBX export + Blender's FBX import")
        assert r["err_blender"] <= 1e-3
        assert r["bones_after_fbx"] == 24
        assert r["err_fbx"] <= 1e-3
        assert r["motion_range"] > 0.3  # the motions move: the comparison is not trivial
        assert r["fps"] == [30, 1.0]


LEG_JOINTS = {f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee")}
RIGS = ("rigify_metarig", "rigify_generated", "mixamo", "mixamo_plain", "unreal", "vrm", "auto")


def test_retarget_onto_the_rigs_people_have(any_blender, clip, tmp_path):
    """Issue 26: a real clip (Bandai-Namco BVH -> SMPL) retargeted onto Rigify's meta-rig and the
    rig Rigify generates from it (keyed on its FK controls, IK/FK switched to FK, measured on the
    DEF- bones), a Mixamo rig as its FBX arrives (Y-up centimetres under 0.01, 'mixamorig:') and
    one without the namespace, an Unreal (UE5) and a VRoid (VRM) skeleton of other proportions,
    and an unknown rig only the automatic map reads; all built in the test, A-posed, random rolls.
    Directions alone: every mapped bone within 2 degrees of SMPL's direction on every frame.
    Planted feet (the default): foot skating (vmdm.foot_skating, the metric's measure, in the
    source's size) at most 1.2x the source's, arms, spine and head still within 2 degrees; hips
    and knees move as the leg IK needs (printed)."""
    out = tmp_path / "retarget.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_retarget.py", clip, out, tmp_path, timeout=1500)
    results = json.loads(out.read_text())
    source = results["source_skating"]["speed"]
    print(f"SMPL source: foot skating {source:.4f} m/s (contact fraction {results['source_skating']['contact_fraction']:.2f})")
    for rig in RIGS:
        free, planted = results[f"{rig}_unplanted"], results[rig]
        legs = max(v for n, v in planted["per_bone_max_deg"].items() if n in LEG_JOINTS)
        legs_p95 = max(v for n, v in planted["per_bone_p95_deg"].items() if n in LEG_JOINTS)
        rest = max(v for n, v in planted["per_bone_max_deg"].items() if n not in LEG_JOINTS)
        print(f"retarget onto {rig} ({planted['map']} map, {planted['bones']} joints x {planted['frames']} frames, "
              f"{planted['passes']} pass(es), {planted['seconds']:.1f} s): bone-direction error max {free['max_deg']:.4f} deg "
              f"(directions alone); planted feet: skating {planted['skating']['speed']:.4f} m/s = "
              f"{planted['skating']['speed'] / source:.2f}x the source's (directions alone "
              f"{free['skating']['speed'] / source:.2f}x), arms/spine/head max {rest:.4f} deg, hips/knees max {legs:.1f} deg (p95 {legs_p95:.1f}), "
              f"root scale {planted['scale']:.3f}, travel {planted['pelvis_travel'][0] / (planted['pelvis_travel'][1] * planted['scale']):.3f}x the scaled path")
        for name, r in ((f"{rig}_unplanted", free), (rig, planted)):
            assert r["missing"] == [], name
            assert r["bones"] == 24, name
            assert r["facing_max_deg"] <= 2.0, name
            travel_target, travel_smpl = r["pelvis_travel"]
            # Directions alone the root follows SMPL's path scaled; with Plant Feet the target's own
            # strides (root_following_feet), measured within 10% of that.
            assert travel_target == pytest.approx(travel_smpl * r["scale"], rel=0.02 if r is free else 0.10), name
        assert free["max_deg"] <= 2.0, (rig, free["worst_bone"], free["per_bone_max_deg"])
        assert rest <= 2.0, (rig, planted["per_bone_max_deg"])
        assert legs <= 8.0, (rig, planted["per_bone_max_deg"])  # 9-13 degrees before the root followed the feet
        assert planted["skating"]["speed"] <= 1.2 * source, (rig, planted["skating"], source)
        assert planted["planted"] and min(planted["planted"].values()) > 0
    follow = results["root_follow"]
    assert follow["stance_drift"] < 1e-9 and follow["per_frame_back"] == pytest.approx(0.2), follow
    assert follow["cyclic_end"] < 1e-9, follow
    for name in ("rigify_metarig_twist", "mixamo_twist"):
        assert results[name]["max_deg"] <= 2.0 and results[name]["twist_mean_deg"] <= 5.0, name
    assert results["mixamo"]["scale"] == pytest.approx(1.15, rel=1e-3)  # the test rig is SMPL scaled by 1.15
    assert results["mixamo"]["map"] == results["mixamo_plain"]["map"] == "mixamo"
    assert (results["unreal"]["map"], results["vrm"]["map"]) == ("unreal", "vrm")
    gen = results["rigify_generated"]
    assert gen["map"] == "rigify_generated"  # chosen by 'auto'
    assert gen["ik_fk"] == {"thigh_parent.L": 1.0, "thigh_parent.R": 1.0, "upper_arm_parent.L": 1.0,
                            "upper_arm_parent.R": 1.0}  # FK: the motion plays when the file is opened
    assert len(gen["ik_fk_keyed"]) == 4
    assert {"torso", "spine_fk", "thigh_fk.L", "shin_fk.L", "foot_fk.L", "upper_arm_fk.R", "forearm_fk.R", "hand_fk.R",
            "neck", "head"} <= set(gen["keyed"])
    assert not [b for b in gen["keyed"] if b.startswith(("DEF-", "ORG-", "MCH-"))]
    auto = results["auto_map"]
    print(f"auto map of the renamed rig: {auto['described']}")
    assert auto["bones"] == auto["expected"] and auto["unmatched_joints"] == []
    assert {"Prop_Sword", "Cape"} <= set(auto["unmapped_bones"])
    assert auto["detect_op"] == ["FINISHED"] and auto["save_op"] == ["FINISHED"]
    assert auto["saved_preset"] and auto["saved_bones"] == auto["expected"]
    assert results["auto"]["map"] == "auto map"
    assert "no bone-map preset fits" in results["junk_error"] and "automatic map found only 0 of 24" in results["junk_error"]


@pytest.mark.parametrize("engine", ENGINES)
def test_operators_succeed_and_report_errors(any_blender, tiny_model, clip, tmp_path, engine):
    out = tmp_path / "ops.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_operators.py", tiny_model, clip, tmp_path, out,
                env={"VMDM_ENGINE": engine})
    results = json.loads(out.read_text())
    failed = {k: r for k, r in results.items() if not r["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    for key in ("generate_missing_model", "import_bad_file", "retarget_nothing_selected", "export_fbx_nothing_selected"):
        print(f"{key}: {results[key]['message'].strip()}")
    assert len(results) >= 20


@pytest.mark.parametrize("vmdm_path,engine", [(None, "auto"), ("/nonexistent/vmdm/python", "blender"),
                                              ("/nonexistent/vmdm/python", "auto")])
def test_addon_installs_and_finds_vmdm(any_blender, tmp_path, vmdm_path, engine):
    """Enabled as Preferences does it, from a user scripts folder where the add-on is a symlink,
    with vmdm NOT on PYTHONPATH: the default preference (<repo>/build/python) finds it; a wrong
    preference with the engine In Blender gives the panel's message and the operators report it;
    with Auto the add-on falls back to the separate-process engine and works without vmdm."""
    addons = tmp_path / "scripts" / "addons"
    addons.mkdir(parents=True)
    (addons / "vmdm_blender").symlink_to(ROOT / "addon" / "vmdm_blender")
    out = tmp_path / "find.json"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VMDM_PYTHON_PATH")}
    env = any_blender.env(env, pythonpath=[])
    env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "scripts")
    env["VMDM_ENGINE"] = engine
    if BUILD_PY.resolve() != (ROOT / "build" / "python").resolve():
        env["VMDM_PYTHON_PATH"] = str(BUILD_PY)  # VMDM_BUILD elsewhere: the default would not be it
    cmd = any_blender.command(BLENDER_TESTS / "addon_find_vmdm.py", out, *([vmdm_path] if vmdm_path else []))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["enabled"] and r["bl_info_blender"] == [3, 4, 0]
    if vmdm_path is None:
        assert r["vmdm_ok"], r["message"]
        assert r["engine_mode"] == "IN_BLENDER"
        assert r["vmdm_file"].startswith(str(BUILD_PY.resolve())) or r["vmdm_file"].startswith(str(BUILD_PY))
        assert r["create_rig"] == "FINISHED"
    elif engine == "auto":  # _core cannot be imported: the engine runs as a separate process
        assert r["vmdm_ok"] and r["engine_mode"] == "PROCESS", r["message"]
        assert "separate process" in r["message"] and vmdm_path in r["message"]
        assert r["create_rig"] == "FINISHED" and not r["vmdm_imported"]
    else:
        assert not r["vmdm_ok"]
        assert vmdm_path in r["message"] and "vmdm python path" in r["message"]
        assert r["create_rig"].startswith("Error:") and "Traceback" not in r["create_rig"]


def test_engine_separate_process(any_blender, tmp_path):
    """Issue 25, "an engine outside Blender's Python": the add-on where vmdm._core cannot be imported
    (its module path an empty folder, build/python off PYTHONPATH), so Auto runs `vmdm sample` as a
    child process.  Every sampling operator (Generate, a long scheduled Generate, In-between,
    Follow Path, Regenerate Upper Body), cancel (the child stopped, nothing changed), a child killed
    mid-run and a corrupt model (error reports, the scene unchanged), Reload Model, Loop refused,
    the resident server; vmdm never imported.  The motions baked equal the same seeds sampled with
    the Python API (FK positions within 0.1 mm: the npz's float32 and the F-curves' float32)."""
    import numpy as np

    vmdm = pytest.importorskip("vmdm")
    model = ROOT / "models" / "default.pt"
    if not model.is_file():
        pytest.skip(f"SKIPPED: {model} not found")
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "process.json"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VMDM_ENGINE", "VMDM_ENGINE_SERVE")}
    env = any_blender.env(env, pythonpath=[ROOT / "addon"])
    env["VMDM_PYTHON_PATH"] = str(empty)
    t = time.perf_counter()
    proc = subprocess.run(any_blender.command(BLENDER_TESTS / "addon_separate_process.py", model, tmp_path, out),
                          capture_output=True, text=True, timeout=600, env=env)
    seconds = time.perf_counter() - t
    assert out.exists(), proc.stdout[-4000:] + proc.stderr[-4000:]
    r = json.loads(out.read_text())
    failed = {k: v for k, v in r.items() if not v["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    assert len(r) >= 20
    served = r["resident_server"]["seconds"]
    print(f"separate-process engine in {any_blender.name}: {len(r)} checks in {seconds:.1f} s; resident server: "
          f"first generate {served[0]:.2f} s (start + warm-up), next {served[1]:.2f} s; {r['child_killed_is_an_error']['message']}")

    motions = json.loads((tmp_path / "motions.json").read_text())
    m = vmdm.load_model(model)
    # the engine samples at the panel's precision "auto": bf16 where the CPU multiplies it natively
    same = dict(steps=10, seed=3, precision="bf16" if vmdm.has_fast_bf16() else "fp32")
    expect = {"walk_seed3": m.sample(num=2, labels={"content": "walk"}, **same)[0],
              "walk_seed3_v1": m.sample(num=2, labels={"content": "walk"}, **same)[1],
              "long": m.generate_long(90, schedule=[(0, {"content": "walk"}), (48, {"content": "run"})],
                                      labels={"content": "walk"}, **same)[0]}
    expect["served"] = expect["walk_seed3"]
    for key, motion in expect.items():
        got = vmdm.fk(np.array(motions[key]["poses"]), np.array(motions[key]["trans"]))
        err = float(np.abs(got - motion.positions).max())
        print(f"  {key}: baked out of process vs Model.sample in Python, max joint difference {err * 1000:.4f} mm")
        assert err < 1e-4, key


def test_numpy_geometry_matches_the_core():
    """npgeom.py (the separate-process mode's numpy conversions, skeleton and meta reader) against
    vmdm's C++ ones: rotations at random, zero and near-pi angles, the SMPL-24 skeleton, a
    checkpoint's meta data."""
    import importlib.util
    import sys
    import types

    import numpy as np

    vmdm = pytest.importorskip("vmdm")
    pkg = types.ModuleType("vmdm_blender_np")  # the two modules without the add-on's bpy-importing package
    pkg.__path__ = [str(ROOT / "addon" / "vmdm_blender")]
    sys.modules["vmdm_blender_np"] = pkg
    try:
        loaded = {}
        for name in ("runtime", "npgeom", "engine"):
            spec = importlib.util.spec_from_file_location(f"vmdm_blender_np.{name}",
                                                          ROOT / "addon" / "vmdm_blender" / f"{name}.py")
            loaded[name] = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = loaded[name]
            spec.loader.exec_module(loaded[name])
        g, engine = loaded["npgeom"], loaded["engine"]
        rng = np.random.default_rng(0)
        aa = rng.normal(size=(400, 24, 3))
        aa[0, :3] = 0.0
        aa[1, 0], aa[1, 1], aa[1, 2] = [np.pi, 0, 0], [0, 1e-9, 0], [0, 0, np.pi - 1e-7]
        R = vmdm.axis_angle_to_matrix(aa)
        assert np.abs(g.axis_angle_to_matrix(aa) - R).max() < 1e-12
        q = vmdm.matrix_to_quaternion(R)
        assert np.abs(g.matrix_to_quaternion(R) - q).max() < 1e-12
        assert np.abs(g.quaternion_to_matrix(q) - vmdm.quaternion_to_matrix(q)).max() < 1e-12
        assert np.abs(g.axis_angle_to_matrix(g.matrix_to_axis_angle(R)) - R).max() < 1e-12
        assert np.abs(g.matrix_to_axis_angle(R[2:]) - vmdm.matrix_to_axis_angle(R[2:])).max() < 1e-9
        flipped = q * np.where(rng.random((400, 24, 1)) < 0.5, -1.0, 1.0)
        assert np.array_equal(g.quaternion_continuity(flipped, 0), vmdm.quaternion_continuity(flipped, time_dim=0))
        s, c = g.skeleton("smpl24"), vmdm.skeleton("smpl24")
        assert s.names == list(c.names) and s.parents == list(c.parents)
        assert np.array_equal(s.rest_joints, np.asarray(c.rest_joints))
        assert g.axes.YUP_TO_BLENDER is not None and np.array_equal(g.axes.points_to_blender([[1, 2, 3]]), [[1, -3, 2]])
        model = ROOT / "models" / "default.pt"
        if model.is_file():
            ours, core = engine.read_model_meta(str(model)), vmdm._core.read_model_meta(str(model))
            assert {k: v for k, v in ours.items() if k != "net"} == {k: v for k, v in core.items() if k != "net"}
            assert json.loads(ours["net"]) == json.loads(core["net"])
        with pytest.raises(ValueError, match="not a readable vMDM checkpoint"):
            engine.read_model_meta(__file__)
    finally:
        for name in [n for n in sys.modules if n.startswith("vmdm_blender_np")]:
            del sys.modules[name]


def _need_window(blender):
    if blender.module:
        pytest.skip(f"SKIPPED in {blender.name}: bpy as a Python module opens no window and runs no event loop, "
                    "so the modal path (timers between events, Esc) runs in Debian's Blender only")


@pytest.mark.parametrize("engine", ENGINES)
def test_generate_modal_in_ui(any_blender, tiny_model, tmp_path, engine):
    """The Generate button's path in Blender with a window: the modal operator samples in a thread
    while the UI runs (timer ticks on the main thread), shows progress, bakes at the end, and Esc
    cancels without baking.  Needs a display: runs under xvfb-run (Debian package xvfb)."""
    import shutil

    _need_window(any_blender)
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        pytest.skip("SKIPPED: xvfb-run not installed (apt-get install xvfb) - the modal UI path is not tested")
    out = tmp_path / "modal.json"
    env = dict(os.environ, TEMP=str(tmp_path), TMPDIR=str(tmp_path), VMDM_ENGINE=engine)
    env["PYTHONPATH"] = os.pathsep.join([str(BUILD_PY), str(ROOT / "addon"), env.get("PYTHONPATH", "")])
    cmd = [xvfb, "-a", any_blender.exe, "--factory-startup", "-noaudio", "--enable-event-simulate",
           "--python", str(BLENDER_TESTS / "addon_modal_ui.py"), "--", str(tiny_model), str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert out.exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["ok"], r.get("error")
    print(f"modal Generate: {r['ticks_while_sampling']} UI timer ticks while sampling, progress seen up to "
          f"{100 * r['max_fraction']:.0f}%, Esc at {100 * r['fraction_at_esc']:.0f}% cancelled it")
    assert r["invoke"] == ["RUNNING_MODAL"]
    assert len(r["actions_after_first"]) == 2 and r["rig"]
    assert r["ui_ran_while_sampling"] and r["ticks_while_sampling"] >= 3 and r["max_fraction"] > 0
    assert r["fraction_at_esc"] < 1.0 and r["actions_after_cancel"] == r["actions_after_first"]


def test_bake_speed(any_blender, tmp_path):
    out = tmp_path / "speed.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_speed.py", out)
    r = json.loads(out.read_text())
    print(f"bake speed, 64 frames x 24 bones ({r['keys_per_bake']} keys): median {r['median_ms']:.2f} ms, "
          f"best {r['best_ms']:.2f} ms over {r['repeats']} bakes (target < 50 ms)")
    assert r["keys_per_bake"] == 64 * (24 * 4 + 3)
    # The best of the repeats, not the median: a shared, loaded machine moves the median past 50 ms in
    # every Blender, while a keyframe_insert loop (the regression this guards) is ~10x slower at best.
    assert r["best_ms"] < 50.0


def _batch(blender, *args):
    t = time.perf_counter()
    proc = subprocess.run(blender.command(ROOT / "scripts" / "batch_bake.py", *args), capture_output=True, text=True,
                          timeout=600, env=blender.env(pythonpath=[BUILD_PY]))
    summary = [line for line in proc.stdout.splitlines() if line.startswith("batch_bake summary")]
    return proc, time.perf_counter() - t, summary[0] if summary else ""


def test_batch_bake_20_fbx_then_skip_then_overwrite(any_blender, tiny_model, tmp_path):
    out = tmp_path / "batch"
    proc, seconds, summary = _batch(any_blender, "--model", tiny_model, "--label", "content=walk", "--num", 20,
                                    "--out", out, "--format", "fbx", "--steps", 50)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(f"batch of 20 motions to FBX (tiny model, DDIM 50 steps): {seconds:.2f} s wall including Blender start-up; "
          f"{summary}")
    files = sorted(out.glob("*.fbx"))
    assert [f.name for f in files] == sorted(["walk_seed0.fbx"] + [f"walk_seed0_v{i}.fbx" for i in range(1, 20)])
    assert not list(out.glob(".*"))  # no temporary files left
    assert "20 written, 0 skipped" in summary
    mtimes = {f: f.stat().st_mtime_ns for f in files}

    proc, _, summary = _batch(any_blender, "--model", tiny_model, "--label", "content=walk", "--num", 21, "--out", out,
                              "--format", "fbx", "--steps", 5)
    assert proc.returncode == 0 and "1 written, 20 skipped" in summary, summary
    assert all(f.stat().st_mtime_ns == m for f, m in mtimes.items())  # existing files untouched

    proc, _, summary = _batch(any_blender, "--model", tiny_model, "--label", "content=walk", "--num", 2, "--out", out,
                              "--format", "blend", "--steps", 5, "--overwrite", "--seed", 3)
    assert proc.returncode == 0 and "2 written, 0 skipped" in summary, summary
    assert sorted(f.name for f in out.glob("*.blend")) == ["walk_seed3.blend", "walk_seed3_v1.blend"]


def test_batch_bake_reports_bad_labels_and_has_help(any_blender, tiny_model, tmp_path):
    proc, _, _ = _batch(any_blender, "--model", tiny_model, "--label", "content=flying", "--out", tmp_path)
    assert proc.returncode == 2
    assert "content=flying" in proc.stderr and "walk" in proc.stderr
    proc, _, _ = _batch(any_blender, "--help")
    assert proc.returncode == 0 and "--overwrite" in proc.stdout and "--format" in proc.stdout


def test_blend_samples_open_and_are_small(any_blender, tmp_path):
    samples = sorted((ROOT / "blend_samples").glob("*.blend"))
    if not samples:
        pytest.skip("SKIPPED: no blend_samples yet (scripts/make_blend_samples.py makes them)")
    out = tmp_path / "samples.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_blend_samples.py", out, *samples)
    r = json.loads(out.read_text())
    readme = (ROOT / "blend_samples" / "README.md").read_text()
    for path in samples:
        info = r[str(path)]
        print(f"{path.name}: {path.stat().st_size / 1024:.0f} KiB, armatures {info['armatures']}, actions {info['actions']}")
        assert path.stat().st_size < 1024 * 1024
        assert info["animated_armatures"] >= 1
        assert path.name in readme


@pytest.mark.parametrize("engine", ENGINES)
def test_control_operators(any_blender, tmp_path, engine):
    """Issue 12 in Blender, with the bundled model (DDIM 10 steps): the panel's length and label
    schedule; In-between Keyed Poses on three poses keyed on a rig (keys kept within 2 cm, every
    frame between filled); Follow Path along a Bezier curve (the pelvis within 10 cm of it on
    average); Regenerate Upper Body (legs unchanged); user errors, cancel (scene unchanged) and
    undo (the previous action back), all as Blender evaluates the rigs."""
    model = ROOT / "models" / "default.pt"
    if not model.is_file():
        pytest.skip(f"SKIPPED: {model} not found")
    out = tmp_path / "control.json"
    t = time.perf_counter()
    run_blender(any_blender, BLENDER_TESTS / "addon_control.py", model, out, timeout=300, env={"VMDM_ENGINE": engine})
    seconds = time.perf_counter() - t
    r = json.loads(out.read_text())
    failed = {k: v for k, v in r.items() if not v["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    assert r["engine_mode"]["message"] == {"blender": "IN_BLENDER", "process": "PROCESS"}[engine]
    print(f"engine: {r['engine_mode']['message']}")
    ib, fp, ub = r["inbetween"], r["follow_path"], r["regenerate_upper_body"]
    print(f"control in Blender ({seconds:.1f} s with start-up): in-between of 3 keys over 81 frames: joint error at "
          f"the keys mean {[round(e * 1000, 4) for e in ib['key_error_mean_m']]} mm, max {ib['key_error_max_m'] * 1000:.4f} "
          f"mm, largest joint step {ib['max_joint_step_m'] * 100:.1f} cm/frame; follow path: pelvis to curve mean "
          f"{fp['mean_distance_m'] * 100:.2f} cm, max {fp['max_distance_m'] * 100:.2f} cm; regenerate upper body "
          f"({ub['label']}): legs max {ub['legs_max_error_m'] * 1000:.4f} mm, arms moved {ub['arms_mean_change_m'] * 100:.1f} "
          f"cm on average; walk/run schedule: {r['generate_long_moves']}")
    for op in ("inbetween", "follow_path", "regenerate"):
        assert r[f"{op}_cancel"]["status"] == "CANCELLED" and r[f"{op}_undo"]["status"] == "FINISHED"
    assert ib["key_error_max_m"] <= 0.02 and ib["keys_per_curve"] == [81]
    assert fp["mean_distance_m"] <= 0.10
    assert ub["legs_max_error_m"] <= 1e-3
    assert len([k for k in r if k.startswith("schedule_")]) == 9
    assert len(r) >= 30


@pytest.mark.parametrize("engine", ENGINES)
def test_control_modal_in_ui(any_blender, tmp_path, engine):
    """In-between Keyed Poses from its button (INVOKE_DEFAULT, Blender with a window under Xvfb):
    modal with progress while the UI runs, baked at the end; Esc cancels and the scene is unchanged."""
    import shutil

    _need_window(any_blender)
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        pytest.skip("SKIPPED: xvfb-run not installed (apt-get install xvfb) - the modal UI path is not tested")
    model = ROOT / "models" / "default.pt"
    if not model.is_file():
        pytest.skip(f"SKIPPED: {model} not found")
    out = tmp_path / "control_modal.json"
    env = dict(os.environ, TEMP=str(tmp_path), TMPDIR=str(tmp_path), VMDM_ENGINE=engine)
    env["PYTHONPATH"] = os.pathsep.join([str(BUILD_PY), str(ROOT / "addon"), env.get("PYTHONPATH", "")])
    cmd = [xvfb, "-a", any_blender.exe, "--factory-startup", "-noaudio", "--enable-event-simulate",
           "--python", str(BLENDER_TESTS / "addon_control_modal.py"), "--", str(model), str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert out.exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["ok"], r.get("error")
    assert r["invoke"] == ["RUNNING_MODAL"] and r["ui_ran"] and r["ticks_while_sampling"] >= 3
    assert r["new_action"] != r["keyed_action"] and r["frame_range"] == [1.0, 81.0] and r["keys_per_curve"] == [81]
    assert r["esc"] and r["cancelled"] and r["unchanged_after_cancel"]


def test_panel_fits_the_default_sidebar(any_blender, root_dir, tmp_path):
    """Issue 25, "the panel at its default width": every label, button, field name and menu item
    of the vMDM panels fits the sidebar at its default width (220 px at UI scale 1), measured with
    blf in this Blender's UI font, in a fresh scene, after a Generate of takes, while sampling,
    with no model file and with vmdm missing (long messages wrapped); every property and operator
    drawn has a tooltip; Frame New Rig is a no-op without a window."""
    out = tmp_path / "fit.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_panel_fit.py", root_dir / "models" / "default.pt", out)
    r = json.loads(out.read_text())
    scenes = {k: v for k, v in r.items() if isinstance(v, dict) and "failures" in v}
    print(f"panel fit in {r['blender']} (UI scale {r['scale']:g}, {r['content_width']:.0f} px for items): "
          + ", ".join(f"{k} {v['checked']} items" for k, v in scenes.items()))
    assert r["generate"] == ["FINISHED"]
    assert len(scenes) == 6 and all(v["checked"] >= 30 for v in scenes.values())
    assert {k: v["failures"] for k, v in scenes.items() if v["failures"]} == {}
    assert r["frame_without_window"] == dict(rigs=2, moved=0, background=True)


def test_panel_width_and_frame_new_rig_in_ui(any_blender, root_dir, tmp_path):
    """In Blender with a window (Xvfb at 96 dpi: UI scale 1): the sidebar opens 220 px wide and the
    panel draws at that width; Generate (EXEC_DEFAULT and modal) frames the new rig when the view
    looks elsewhere, not when Frame New Rig is off, not when the rig is in view, not in a camera view."""
    import shutil

    _need_window(any_blender)
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        pytest.skip("SKIPPED: xvfb-run not installed (apt-get install xvfb) - the panel is not tested in a window")
    out = tmp_path / "panel_ui.json"
    env = dict(os.environ, TEMP=str(tmp_path), TMPDIR=str(tmp_path))
    env["PYTHONPATH"] = os.pathsep.join([str(BUILD_PY), str(ROOT / "addon"), env.get("PYTHONPATH", "")])
    cmd = [xvfb, "-a", "-s", "-screen 0 1920x1080x24 -dpi 96", any_blender.exe, "--factory-startup", "-noaudio",
           "--enable-event-simulate", "--python", str(BLENDER_TESTS / "addon_panel_ui.py"), "--",
           str(root_dir / "models" / "default.pt"), str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=env)
    assert out.exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["ok"], r.get("error")
    print(f"sidebar default width {r['sidebar_width']} px at UI scale {r['ui_scale']:g} "
          f"({r['content_width']:.0f} px for the panel's items); Frame New Rig moved the view from "
          f"{r['exec']['away'][0]} to {[round(v, 2) for v in r['exec']['after']]}")
    assert r["ui_scale"] == 1.0 and r["sidebar_width"] == r["expected_width"] == 220
    assert r["draw_widths"] == [220]
    for key in ("exec", "modal"):
        assert r[key]["rigs"] == 1 and r[key]["shows_rig"], (key, r[key])
        assert r[key]["after"] != r[key]["away"][0], key
    assert r["modal_invoke"] == ["RUNNING_MODAL"]
    assert r["off"]["rigs"] == 1 and not r["off"]["shows_rig"] and r["off"]["after"] == r["off"]["away"]
    assert r["in_view"]["shows_rig"] and r["in_view"]["after"] == r["in_view"]["before"]
    assert r["camera"]["rigs"] == 1 and r["camera"]["after"] == r["camera"]["before"]


def _assimp_animations(assimp, path):
    """The animation (take) names `assimp info` lists for ``path``."""
    proc = subprocess.run([assimp, "info", str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    count = next(int(line.split(":")[1]) for line in lines if line.startswith("Animations:"))
    names = []
    if "Named Animations:" in lines:
        for line in lines[lines.index("Named Animations:") + 1:]:
            if not line.strip():
                break
            names.append(line.strip().strip("'"))
    return count, names


def test_addon_reliability(any_blender, tmp_path):
    """Issue 13, "Work is never lost", in Blender (bundled model, DDIM 2 steps): enable / disable /
    re-enable twice; every operator on the wrong object, with a missing, garbage or truncated model
    reports an error, prints no traceback and changes nothing; so does Reload Model, naming the
    file (also one with flipped bytes in its weights), and a good model then reloads and
    generates; a failed, cancelled or half-baked
    generation leaves the scene as it was; undo after a bake restores it (redo brings it back);
    the FBX has one take, named after the rig's action (read with assimp, Debian's assimp-utils)."""
    import shutil

    model = ROOT / "models" / "default.pt"
    if not model.is_file():
        pytest.skip(f"SKIPPED: {model} not found")
    out = tmp_path / "reliability.json"
    t = time.perf_counter()
    run_blender(any_blender, BLENDER_TESTS / "addon_reliability.py", model, tmp_path, out, timeout=300)
    seconds = time.perf_counter() - t
    r = json.loads(out.read_text())
    failed = {k: v for k, v in r.items() if not v["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    errors = [k for k, v in r.items() if v.get("status") == "ERROR"]
    print(f"add-on reliability ({seconds:.1f} s with start-up): {len(r)} checks, {len(errors)} error reports, e.g. "
          f"{r['generate_motion_truncated_model_rig']['message'].strip()!r}")
    for op in ("add_mannequin", "inbetween", "regenerate", "follow_path", "retarget", "import_missing_file",
               "import_corrupt_file"):
        assert all(f"{op}_{what}" in r for what in ("none", "mesh", "camera", "armature")), op
    for op in ("generate_motion", "inbetween_keys", "follow_path", "regenerate_upper_body"):
        assert all(f"{op}_{bad}_model_{what}" in r for bad in ("missing", "garbage", "truncated")
                   for what in ("rig", "camera")), op
    for key in ("reload_model_missing", "reload_model_garbage", "reload_model_truncated", "reload_model_flipped",
                "reload_good_model_after_corrupt", "generate_after_corrupt_reload",
                "generate_fails_in_sampling", "generate_cancelled", "generate_fails_while_baking_new_rig",
                "generate_fails_while_baking_existing_rig", "undo_generate_new_rig", "undo_generate_existing_rig"):
        assert key in r
    assert len(r["enable_disable_twice"]["cycle"]) == 5 and r["operator_runs_after_reenable"]["status"] == "FINISHED"

    assimp = shutil.which("assimp")
    if assimp is None:
        pytest.skip("SKIPPED (FBX take names only): assimp not installed (apt-get install assimp-utils)")
    fbx = r["fbx"]
    for path in fbx["files"]:
        count, names = _assimp_animations(assimp, path)
        print(f"{os.path.basename(path)}: {count} take(s) {names}")
        assert count == 1 and names == [fbx["action"]], (path, count, names)
    assert fbx["action"] != fbx["other_action"] and fbx["action"].startswith("walk_seed")


def test_manifest_passes_blenders_extension_builder(tmp_path):
    """addon/vmdm_blender builds into an extension zip with Blender's own builder and the zip
    validates (bl_pkg's blender_ext.py from the bpy 5.0 wheel, which runs without Blender): 4.2+
    refuses a manifest it cannot parse, e.g. a tagline over 64 characters."""
    import zipfile

    tools = sorted((ROOT / ".cache").glob("venv-bpy-5.0/lib/python3.11/site-packages/bpy/5.*/scripts/addons_core/"
                                          "bl_pkg/cli/blender_ext.py"))
    if not tools:
        pytest.skip("SKIPPED: no bpy 5.0 venv (scripts/setup_bpy.sh 5.0) for Blender's extension builder")
    python = str(ROOT / ".cache" / "venv-bpy-5.0" / "bin" / "python")
    build = subprocess.run([python, str(tools[-1]), "build", "--source-dir", str(ROOT / "addon" / "vmdm_blender"),
                            "--output-dir", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    [zip_path] = tmp_path.glob("vmdm_blender-*.zip")
    check = subprocess.run([python, str(tools[-1]), "validate", str(zip_path)], capture_output=True, text=True,
                           timeout=120)
    assert check.returncode == 0 and "Success" in check.stdout, check.stdout[-2000:] + check.stderr[-2000:]
    names = zipfile.ZipFile(zip_path).namelist()
    assert {"blender_manifest.toml", "__init__.py", "compat.py"} <= set(names)
    assert not [n for n in names if "__pycache__" in n]


def _assimp_tracks(assimp, path):
    """Read back by assimp (`assimp dump`, XML): ({node: static 4x4}, {node: (F, 3) position keys}, take names)."""
    import xml.etree.ElementTree as ET

    import numpy as np

    out = pathlib.Path(str(path) + ".xml")
    proc = subprocess.run([assimp, "dump", str(path), str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    root = ET.parse(out).getroot()
    nodes = {n.get("name"): np.array(n.find("Matrix4").text.split(), float).reshape(4, 4) for n in root.iter("Node")}
    tracks = {a.get("node"): np.array([k.text.split() for k in a.find("PositionKeyList")], float)
              for a in root.iter("NodeAnim")}
    return nodes, tracks, [a.get("name") for a in root.iter("Animation")]


def test_root_motion_loops_and_takes(any_blender, root_dir, tmp_path):
    """Issue 26 in Blender, with the bundled model: (1) root motion for engines, FBX read back by
    assimp (Debian's assimp-utils) as an independent reader: with a root bone the root's track
    carries the pelvis's horizontal travel and the hips' track keeps one horizontal place, in the
    engine's units (Unreal cm, Unity m); in place, the pelvis stays over the origin and the travel
    is stored (custom properties, animated in Blender); (2) loops baked as cyclic actions (Cycles
    modifiers, the root repeating with offset when travelling) that play on cycle after cycle;
    (3) takes side by side, labelled, and Keep This Take (no target, or onto an SMPL rig) in one
    undo step."""
    import shutil

    import numpy as np

    out = tmp_path / "engine.json"
    run_blender(any_blender, BLENDER_TESTS / "addon_engine.py", root_dir / "models" / "default.pt", tmp_path, out)
    results = json.loads(out.read_text())
    failed = {k: r for k, r in results.items() if not r["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    for key in ("root_bone_in_blender", "in_place_in_blender", "loop_walk_cyclic_action", "loop_bye_cyclic_action",
                "takes_laid_out", "keep_take_onto_smpl_rig"):
        print(key, {k: v for k, v in results[key].items() if k != "ok"})
    expected = results["expected"]
    assimp = shutil.which("assimp")
    if assimp is None:
        pytest.skip("SKIPPED (assimp read-back only): assimp not installed (apt-get install assimp-utils)")
    travel = float(np.linalg.norm(expected["pelvis_travel_m"]))
    pelvis_range = float(np.linalg.norm(expected["pelvis_horizontal_range_m"]))
    for key, units in (("ROOT_BONE/UNREAL", 100.0), ("ROOT_BONE/UNITY", 1.0)):
        nodes, tracks, takes = _assimp_tracks(assimp, expected["files"][key])
        root, hips = tracks["root"], tracks["pelvis"]  # the root's in the armature's axes, the hips' in the root's
        up = 2  # both keep Blender's Z up inside the armature (Unity's Y up is the armature node's rotation)
        root_range = float(np.linalg.norm(np.ptp(root[:, :2], axis=0))) / units
        root_travel = float(np.linalg.norm(root[-1, :2] - root[0, :2])) / units
        hips_range = float(np.ptp(hips[:, :2], axis=0).max()) / units
        print(f"{key}: assimp root track {len(root)} keys, horizontal range {root_range:.3f} m, travel "
              f"{root_travel:.3f} m (pelvis in Blender: range {pelvis_range:.3f} m, travel {travel:.3f} m); hips track "
              f"horizontal range {hips_range * 1e3:.4f} mm, height {hips[:, up].mean() / units:.3f} m; takes {takes}")
        assert len(root) == expected["frames"] and takes == ["walk_seed0"]
        assert root_travel == pytest.approx(travel, rel=0.01) and root_range == pytest.approx(pelvis_range, rel=0.01)
        assert np.abs(root[:, up]).max() < 1e-3 * units  # on the floor
        assert hips_range < 1e-3 and 0.7 < hips[:, up].mean() / units < 1.1  # the hips: one place, at hip height
        lengths = {n: np.linalg.norm(m[:3, 3]) / units for n, m in nodes.items() if n in ("left_knee", "left_ankle")}
        assert 0.3 < lengths["left_knee"] < 0.5 and 0.3 < lengths["left_ankle"] < 0.5, lengths  # the engine's units
    assert np.allclose(_assimp_tracks(assimp, expected["files"]["ROOT_BONE/UNREAL"])[0]["Walker"], np.eye(4))  # Z up
    for key, units in (("IN_PLACE/UNREAL", 100.0), ("IN_PLACE/DEFAULT", 1.0)):
        nodes, tracks, _ = _assimp_tracks(assimp, expected["files"][key])
        hips = tracks["pelvis"]
        print(f"{key}: hips track horizontal range {np.ptp(hips[:, :2], axis=0).max() / units * 1e3:.4f} mm "
              f"(no root bone: {'root' not in nodes})")
        assert "root" not in nodes and np.ptp(hips[:, :2], axis=0).max() / units < 1e-3
        data = pathlib.Path(expected["files"][key]).read_bytes()
        assert b"vmdm_root_travel" in data and b"vmdm_root_motion" in data  # the travel, as node properties
    nodes, tracks, _ = _assimp_tracks(assimp, expected["files"]["NONE/UNITY"])
    assert "root" not in nodes and np.ptp(tracks["pelvis"][:, :2], axis=0).max() > 0.5  # as generated: hips travel
    loop = expected["loop"]
    nodes, tracks, _ = _assimp_tracks(assimp, loop["file"])
    root = tracks["root"] / 100.0
    cycle = root[-1, :2] - root[0, :2]
    print(f"travelling loop, root bone, Unreal: {len(root)} keys (the last is the first one cycle on), travel per cycle "
          f"{np.linalg.norm(cycle):.3f} m (the loop's own {np.linalg.norm(loop['travel_blender_m']):.3f} m)")
    assert len(root) == loop["frames"] and np.allclose(cycle, loop["travel_blender_m"][:2], atol=0.01)
    # Batch baking: a travelling loop with a root bone for Unreal.
    proc, _, summary = _batch(any_blender, "--model", root_dir / "models" / "default.pt", "--label", "content=walk",
                              "--out", tmp_path / "batch", "--steps", 5, "--loop", "travelling", "--root-motion",
                              "root-bone", "--engine", "unreal")
    assert proc.returncode == 0 and "1 written" in summary, proc.stdout[-3000:] + proc.stderr[-3000:]
    nodes, tracks, _ = _assimp_tracks(assimp, tmp_path / "batch" / "walk_seed0.fbx")
    assert len(tracks["root"]) == 65 and np.ptp(tracks["root"][:, :2], axis=0).max() > 50  # cm
    assert np.ptp(tracks["pelvis"][:, :2], axis=0).max() < 0.1
