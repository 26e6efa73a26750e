"""Motion-file readers and the BVH writer against an independent reference: Blender's own BVH importer.

Real files (../shared): Bandai-Namco dataset-1 clips (6 channels on every joint, cm, bones along
local X at rest), the 100STYLE-skeleton clip (CRLF, YXZ channels, cm) and CMU subject 02 (ASF/AMC:
no Blender importer, so plausibility checks). Written files: random SMPL motions through
vmdm._core.write_bvh, in cm and in m, imported by Blender and compared with vMDM's FK.

Blender imports at global_scale 1 and converts Y up to Z up ((x, y, z) -> (x, -z, y)); positions
are compared in vMDM's frame (metres, Y up) per joint, by name. Tolerance: 1e-4 x skeleton height,
against both of Blender's rotation modes (NATIVE Euler curves, the default, and QUATERNION).

Blender computes in float32, and two of its artefacts show in the numbers: with NATIVE Euler curves
it converts each rotation to an Euler triple in another order, which loses up to ~1e-4 rad near
gimbal lock (isolated frames, e.g. ~9e-5 m at a hand in the Bandai dance clip; 7e-7 m in QUATERNION
mode); and a bone pointing within ~1e-4 rad of -Y at rest gets exactly -Y as its axis, so a
connected child loses the small sideways part of its offset (the 100STYLE knees, OFFSET z -0.006 cm:
a constant ~6e-5 m below the knees in both modes). vMDM's reader keeps those in double precision.
"""
import json

import numpy as np
import pytest

from conftest import ROOT, _shared_dir, run_blender

import vmdm
from vmdm import _core, axes

BANDAI_CLIPS = [
    "dataset-1_bow_active_001.bvh",
    "dataset-1_run_active_001.bvh",
    "dataset-1_kick_normal_001.bvh",
    "dataset-1_dance-short_normal_001.bvh",
]
STYLE_CLIP = "100style/example_100style_skeleton.bvh"
TOLERANCE = 1e-4  # x skeleton height


def _frames(num_frames, limit=None, step=1):
    frames = list(range(0, min(num_frames, limit or num_frames), step))
    if limit is None and frames[-1] != num_frames - 1:
        frames.append(num_frames - 1)
    return frames


def _random_smpl_motion(seed, num_frames=30):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(num_frames, 24, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    poses = axis * rng.uniform(0.0, np.pi, size=(num_frames, 24, 1))
    poses[0] = 0.0  # rest pose
    # Gimbal lock of the ZYX channels (y = +-90 deg) and a half turn.
    poses[1, :, :] = [0.0, np.pi / 2, 0.0]
    poses[2, :, :] = [0.0, -np.pi / 2, 0.0]
    poses[3, :, :] = [np.pi - 1e-6, 0.0, 0.0]
    trans = rng.normal(size=(num_frames, 3)) * [1.0, 0.2, 1.0] + [0.0, 0.9, 0.0]
    return poses, trans


def _global_rotations(parents, local):
    G = np.empty_like(local)
    for j, p in enumerate(parents):
        G[:, j] = local[:, j] if p < 0 else G[:, p] @ local[:, j]
    return G


class Reference:
    """Our reading of each file, the frames compared and Blender's positions for them."""

    def __init__(self):
        self.items = {}  # key -> dict(path, frames, ours, scale, expected (optional))
        self.blender = {}


@pytest.fixture(scope="module")
def reference(blender, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bvh_reference")
    ref = Reference()
    shared = _shared_dir() / "data"
    if shared.is_dir():
        for name in BANDAI_CLIPS:
            path = shared / "bandai-namco" / "dataset-1" / "data" / name
            ours = _core.read_bvh(path)
            ref.items[name] = dict(path=path, ours=ours, scale=0.01, frames=_frames(ours["num_frames"]))
        path = shared / STYLE_CLIP
        ours = _core.read_bvh(path)
        # Every one of the first 300 frames and every 10th frame of the rest.
        frames = _frames(ours["num_frames"], limit=300) + list(range(300, ours["num_frames"], 10))
        ref.items["100style"] = dict(path=path, ours=ours, scale=0.01, frames=frames)
    for key, seed, units in [("written_cm", 1, 100.0), ("written_m", 2, 1.0)]:
        poses, trans = _random_smpl_motion(seed)
        path = tmp / f"{key}.bvh"
        _core.write_bvh(path, poses, trans, 30.0, units_per_metre=units)
        ours = _core.read_bvh(path)
        ref.items[key] = dict(path=path, ours=ours, scale=1.0 / units, frames=list(range(len(poses))),
                              expected=vmdm.fk(poses, trans), poses=poses, trans=trans)
    spec = [{"key": k, "path": str(v["path"]), "frames": v["frames"]} for k, v in ref.items.items()]
    (tmp / "spec.json").write_text(json.dumps(spec))
    run_blender(blender, ROOT / "tests" / "blender" / "bvh_reference.py", tmp / "spec.json", tmp / "out.json", timeout=900)
    ref.blender = json.loads((tmp / "out.json").read_text())
    return ref


def _blender_in_vmdm_frame(ref, key, names, mode):
    """Blender's heads and tails for our joint order, in metres and Y up."""
    b = ref.blender[key + "/" + mode]
    idx = [b["names"].index(n) for n in names]
    scale = ref.items[key]["scale"]
    heads = axes.points_from_blender(np.array(b["heads"]))[:, idx] * scale
    tails = axes.points_from_blender(np.array(b["tails"]))[:, idx] * scale
    return heads, tails


def _check_against_blender(ref, key, mode):
    item = ref.items[key]
    ours, frames = item["ours"], item["frames"]
    heads, tails = _blender_in_vmdm_frame(ref, key, ours["names"], mode)
    world = ours["world_positions"][frames]
    height = np.ptp(world[..., 1], axis=1).max()
    err = np.linalg.norm(heads - world, axis=-1)
    # End Sites: Blender puts a leaf bone's tail there (zero-length ones it moves, so skip those).
    G = _global_rotations(ours["parents"], ours["local_rotations"][frames])
    ends = world + np.einsum("fjab,jb->fja", G, ours["end_sites"])
    has_end = np.linalg.norm(ours["end_sites"], axis=-1) > 1e-3
    tail_err = np.linalg.norm(tails - ends, axis=-1)[:, has_end]
    worst = ours["names"][int(np.argmax(err.max(axis=0)))]
    print(f"{key} [{mode}]: {len(frames)} frames x {len(ours['names'])} joints, height {height:.3f} m, "
          f"max |Blender - vMDM| head {err.max():.2e} m ({err.max() / height:.1e} x height, worst {worst}), "
          f"End Site tails {tail_err.max() if tail_err.size else float('nan'):.2e} m over {int(has_end.sum())} joints")
    assert height > 0.5
    assert err.max() <= TOLERANCE * height
    if tail_err.size:
        assert tail_err.max() <= TOLERANCE * height
    # Not a trivial comparison: the motion moves.
    assert np.abs(world - world[:1]).max() > 0.05
    return err, height


MODES = ["NATIVE", "QUATERNION"]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("clip", BANDAI_CLIPS)
def test_bandai_namco_matches_blender(reference, clip, mode):
    if clip not in reference.items:
        pytest.skip(f"SKIPPED: shared data not found at {_shared_dir()} (set VMDM_SHARED)")
    _check_against_blender(reference, clip, mode)
    ours = reference.items[clip]["ours"]
    # Every joint has position channels, so the per-frame offsets are the file's translations.
    assert ours["animated_offsets"] is not None
    assert ours["names"][:2] == ["joint_Root", "Hips"]
    assert ours["fps"] == 30.0


@pytest.mark.parametrize("mode", MODES)
def test_100style_clip_matches_blender(reference, mode):
    if "100style" not in reference.items:
        pytest.skip(f"SKIPPED: shared data not found at {_shared_dir()} (set VMDM_SHARED)")
    _check_against_blender(reference, "100style", mode)
    ours = reference.items["100style"]["ours"]
    assert ours["num_frames"] == 2540 and ours["fps"] == 30.0
    assert ours["animated_offsets"] is None  # only the root has position channels
    # Auto units: centimetres, exactly as if asked for.
    explicit = _core.read_bvh(reference.items["100style"]["path"], length_scale=0.01)
    np.testing.assert_array_equal(explicit["world_positions"], ours["world_positions"])
    assert np.isclose(ours["end_sites"][ours["names"].index("Head")][1], 0.17121337)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("key", ["written_cm", "written_m"])
def test_written_smpl_bvh_matches_blender_and_fk(reference, key, mode):
    item = reference.items[key]
    err, height = _check_against_blender(reference, key, mode)
    # Blender's positions also equal vMDM's FK of the poses written (SMPL joint order).
    names = vmdm.skeleton("smpl24").names
    heads, _ = _blender_in_vmdm_frame(reference, key, names, mode)
    fk_err = np.linalg.norm(heads - item["expected"], axis=-1).max()
    print(f"{key} [{mode}]: max |Blender - vMDM fk| {fk_err:.2e} m ({fk_err / height:.1e} x height)")
    assert fk_err <= TOLERANCE * height
    # And our reader gives the motion back.
    ours = item["ours"]
    idx = [ours["names"].index(n) for n in names]
    np.testing.assert_allclose(ours["world_positions"][:, idx], item["expected"], atol=1e-5)
    np.testing.assert_allclose(ours["root_positions"], item["trans"], atol=1e-6)
    assert ours["fps"] == 30.0


def test_write_bvh_rejects_bad_input(tmp_path):
    poses, trans = _random_smpl_motion(0, num_frames=5)
    with pytest.raises(ValueError):
        _core.write_bvh(tmp_path / "a.bvh", poses[:, :22], trans, 30.0)
    with pytest.raises(ValueError):
        _core.write_bvh(tmp_path / "a.bvh", poses, trans[:2], 30.0)
    bad = poses.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError):
        _core.write_bvh(tmp_path / "a.bvh", bad, trans, 30.0)
    with pytest.raises(ValueError):
        _core.write_bvh(tmp_path / "a.bvh", poses, trans, 0.0)
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_read_bvh_errors_are_value_errors_with_file_and_line(tmp_path):
    path = tmp_path / "broken.bvh"
    path.write_text("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
                    "MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n0 0\n")
    with pytest.raises(_core.MotionFileError, match=r"broken\.bvh:11: expected 3 channel values"):
        _core.read_bvh(path)
    assert issubclass(_core.MotionFileError, ValueError)


# ---- CMU ASF/AMC: no Blender importer; closed-form checks are in tests/cpp/test_asf_amc.cpp ----

@pytest.fixture(scope="module")
def cmu(shared_dir):
    d = shared_dir / "data" / "cmu" / "02"
    return _core.read_asf_amc(d / "02.asf", d / "02_01.amc")


def test_cmu_walk_is_plausible(cmu):
    names, world = cmu["names"], cmu["world_positions"]
    assert cmu["fps"] == 120.0 and cmu["num_frames"] == world.shape[0] > 100
    G = _global_rotations(cmu["parents"], cmu["local_rotations"])
    head_top = world[:, names.index("head")] + np.einsum("fab,b->fa", G[:, names.index("head")],
                                                         cmu["end_sites"][names.index("head")])
    feet = [names.index(n) for n in ("lfoot", "rfoot", "ltoes", "rtoes")]
    floor = world[:, feet, 1].min()
    height = np.median(head_top[:, 1]) - floor
    lowest_foot = world[:, feet, 1].min(axis=1) - floor  # per frame
    print(f"CMU 02_01: {cmu['num_frames']} frames, floor y {floor:.3f} m, height {height:.3f} m, "
          f"lowest foot above floor: median {np.median(lowest_foot):.3f} m, max {lowest_foot.max():.3f} m")
    assert abs(floor) < 0.05  # the capture floor is y = 0
    assert 1.5 < height < 1.9
    assert np.percentile(lowest_foot, 95) < 0.08  # walking: a foot is always near the floor
    # Rigid bones: every joint keeps its distance to its parent over the frames.
    parents = np.array(cmu["parents"])
    lengths = np.linalg.norm(world[:, 1:] - world[:, parents[1:]], axis=-1)
    assert np.abs(lengths - lengths[:1]).max() < 1e-9
    # The subject walks forward: the root travels more than a metre.
    travel = cmu["root_positions"][-1] - cmu["root_positions"][0]
    assert np.linalg.norm(travel) > 1.0
    # Axis frames and dof orders right: the feet point along the walk, the knees bend forward, and
    # the left hip is on the walker's left (Y up, right-handed).
    travel = travel * [1, 0, 1] / np.linalg.norm(travel * [1, 0, 1])
    for side in "lr":
        foot = (world[:, names.index(side + "toes")] - world[:, names.index(side + "foot")]) * [1, 0, 1]
        assert np.median(foot @ travel / np.linalg.norm(foot, axis=1)) > 0.95
        hip, knee, ankle = (world[:, names.index(side + b)] for b in ("femur", "tibia", "foot"))
        assert np.percentile((knee - (hip + ankle) / 2) @ travel, 5) > 0.0
    left = np.cross([0.0, 1.0, 0.0], travel)
    hips = world[:, names.index("lfemur")] - world[:, names.index("rfemur")]
    assert np.median(hips @ left / np.linalg.norm(hips, axis=1)) > 0.95
