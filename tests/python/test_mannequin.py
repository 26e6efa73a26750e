"""The add-on's mannequin body and ground plane, tested inside headless Blender
(tests/blender/addon_mannequin.py): parts follow their bones within 1 mm as Blender evaluates the
mesh, vertex groups are the SMPL bones, the skip options, the ground made once per scene, and every
rig the add-on makes (Generate, Import BVH, batch bake) has one.  Uses the bundled model (a few
DDIM steps) and, when ../shared is there, a Bandai-Namco clip."""
import json
import subprocess

import pytest

from conftest import BUILD_PY, ROOT, _shared_dir, run_blender

MODEL = ROOT / "models" / "default.pt"
CLIP = _shared_dir() / "data" / "bandai-namco" / "dataset-1" / "data" / "dataset-1_walk-left_happy_001.bvh"


def _batch(blender, *args):
    cmd = blender.command(ROOT / "scripts" / "batch_bake.py", "--model", MODEL, "--num", 1, "--steps", 3, *args)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=blender.env(pythonpath=[BUILD_PY]))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def test_mannequin_follows_bones_and_options(any_blender, tmp_path):
    if not MODEL.is_file():
        pytest.skip(f"SKIPPED: no bundled model at {MODEL}")
    _batch(any_blender, "--out", tmp_path / "blend", "--format", "blend")
    _batch(any_blender, "--out", tmp_path / "fbx", "--format", "fbx", "--mannequin")
    batch_files = [tmp_path / "blend" / "vmdm_seed0.blend", tmp_path / "fbx" / "vmdm_seed0.fbx"]
    if not CLIP.is_file():
        print(f"SKIPPED part: the Import BVH rig (no clip at {CLIP})")
    out = tmp_path / "mannequin.json"
    run_blender(any_blender, ROOT / "tests" / "blender" / "addon_mannequin.py", MODEL, out, tmp_path,
                CLIP if CLIP.is_file() else "-", *batch_files)
    r = json.loads(out.read_text())
    failed = {k: v for k, v in r.items() if not v["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    f = r["parts_follow_bones"]
    print(f"mannequin ({r['vertex_groups_are_smpl_bones']['vertices']} vertices, 24 parts) over a baked motion at "
          f"frames {f['frames']}: part centres within {f['centre_err'] * 1e3:.5f} mm of their bones' transforms, "
          f"vertices within {f['vertex_err'] * 1e3:.5f} mm, capsule centres {f['axis_err'] * 1e3:.5f} mm off the bone axes")
    expected = {"vertex_groups_are_smpl_bones", "parts_follow_bones", "ground_once", "api_skip", "setting_skip",
                "add_mannequin_operator", "add_mannequin_reports_no_rig", "ground_per_scene", "generate_rig_has_mannequin", "generate_onto_selected_mannequin", "blend_save_keeps_open_file",
                "fbx_option", "blend_option", "batch_blend_has_mannequin", "batch_fbx_has_mannequin"}
    if CLIP.is_file():
        expected.add("bvh_rig_has_mannequin")
    assert set(r) == expected
    assert r["vertex_groups_are_smpl_bones"]["groups"][0] == "pelvis" and len(r["vertex_groups_are_smpl_bones"]["groups"]) == 24
