"""`vmdm prepare` and `vmdm info` end to end, on fixtures written here (and on ../shared data when present)."""
import json
import math
import pathlib
import pickle
import subprocess

import numpy as np
import pytest

import vmdm

from conftest import VMDM  # $VMDM_CLI (make test-sanitize: the sanitized build's), else $VMDM_BUILD/bin/vmdm

ROOT = pathlib.Path(__file__).resolve().parents[2]
TRAINING_KEYS = {"format", "poses", "trans", "positions", "contacts", "split", "clip", "start", "clip_names",
                 "clip_split", "fps", "window", "stride", "skeleton", "meta"}


def run(*args, check=True, timeout=600):
    if not VMDM.exists():
        pytest.fail(f"{VMDM} is not built")
    proc = subprocess.run([str(VMDM), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"vmdm {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def windows(frames, fps_in, fps_out=30, window=64, stride=16):
    n = math.floor((frames - 1) * fps_out / fps_in + 1e-6) + 1
    return 0 if n < window else (n - window) // stride + 1


def load(path):
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def check_training_file(d, joints, rotations=True):
    assert TRAINING_KEYS <= set(d), TRAINING_KEYS - set(d)
    N, W = d["positions"].shape[:2]
    assert d["positions"].shape == (N, W, joints, 3) and d["positions"].dtype == np.float32
    assert d["poses"].shape == ((N, W, joints, 3) if rotations else (N, W, 0, 3))
    assert d["poses"].dtype == np.float32 and d["trans"].shape == (N, W, 3)
    assert d["contacts"].shape == (N, W, 4) and d["contacts"].dtype == np.uint8
    assert d["split"].shape == (N,) and d["split"].dtype == np.uint8
    assert d["clip"].dtype == np.int32 and d["clip"].max() < len(d["clip_names"])
    assert int(d["window"]) == W
    # canonical: frame-0 pelvis at x = z = 0, floor at y = 0
    assert np.abs(d["positions"][:, 0, 0, [0, 2]]).max() < 1e-4
    assert np.abs(d["positions"][:, :, [7, 8, 10, 11], 1].min(axis=(1, 2))).max() < 1e-4
    # every clip in exactly one split
    for c in np.unique(d["clip"]):
        assert len(np.unique(d["split"][d["clip"] == c])) == 1
    meta = json.loads(str(d["meta"]))
    assert meta["contact"]["max_height_m"] == 0.05 and meta["contact"]["max_vertical_speed_m_per_s"] == 0.10
    # the stored contacts are the one contact rule's (the foot-skating metric and the foot lock use it too)
    import vmdm
    np.testing.assert_array_equal(d["contacts"].astype(bool), vmdm.foot_contacts(d["positions"], float(d["fps"])))
    return N


# ---------------- help and errors ----------------

def test_help_exits_zero():
    for args in (["--help"], ["prepare", "--help"], ["info", "--help"]):
        proc = run(*args)
        assert "Usage" in proc.stdout
    assert "smpl-npz" in run("prepare", "--help").stdout


def test_bad_source_lists_the_valid_ones(tmp_path):
    proc = run("prepare", "--source", "mocap", "--input", tmp_path, "--out", tmp_path / "x.npz", check=False)
    assert proc.returncode != 0
    for name in ("100style", "bandai-namco", "cmu", "bvh", "humanml3d", "humanact12", "smpl-npz"):
        assert name in proc.stderr
    proc = run("prepare", "--source", "smpl-npz", "--input", tmp_path / "nowhere", "--out", tmp_path / "x.npz", check=False)
    assert proc.returncode != 0 and str(tmp_path / "nowhere") in proc.stderr
    proc = run("prepare", "--source", "bvh", "--input", tmp_path, "--out", tmp_path / "x.npz", check=False)
    assert proc.returncode != 0 and "--preset" in proc.stderr
    assert not (tmp_path / "x.npz").exists()


# ---------------- smpl-npz ----------------

def _amass_file(path, frames, fps, dims=156, heading=0.0):
    t = np.arange(frames) / fps
    poses = np.zeros((frames, dims))
    # AMASS is Z up: the upright body has root Rx(+90 deg), then a turn about world Z
    root = vmdm.matrix_to_axis_angle(np.array([[math.cos(heading), -math.sin(heading), 0],
                                               [math.sin(heading), math.cos(heading), 0], [0, 0, 1]])
                                     @ vmdm.axis_angle_to_matrix(np.array([math.pi / 2, 0, 0])))
    poses[:, :3] = root
    poses[:, 3] = 0.4 * np.sin(2 * np.pi * t)    # left hip
    poses[:, 6] = -0.4 * np.sin(2 * np.pi * t)   # right hip
    # upright with Rx(+90 deg), the body faces world -Y: walk that way (turned by the heading), 0.95 m up
    dx, dy = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]]) @ [0.1, -1.2]
    trans = np.stack([dx * t, dy * t, np.full(frames, 0.95)], -1)
    np.savez_compressed(path, poses=poses, trans=trans, mocap_framerate=np.float64(fps), betas=np.zeros(16),
                        gender=np.array("male"), dmpls=np.zeros((frames, 8)))


def test_prepare_smpl_npz(tmp_path):
    src = tmp_path / "amass"
    (src / "CMU" / "01").mkdir(parents=True)
    (src / "KIT" / "3").mkdir(parents=True)
    _amass_file(src / "CMU" / "01" / "01_01_poses.npz", 200, 60)
    _amass_file(src / "CMU" / "01" / "01_02_poses.npz", 400, 120, dims=72, heading=1.0)
    _amass_file(src / "KIT" / "3" / "walk_poses.npz", 50, 100, dims=66)  # 0.5 s: too short
    np.savez(src / "CMU" / "01" / "shape.npz", betas=np.zeros(16), gender=np.array("male"))
    out = tmp_path / "data.npz"
    proc = run("prepare", "--source", "smpl-npz", "--input", src, "--out", out, "--test-fraction", 0.5, "--seed", 1)
    assert "windows:" in proc.stdout and "skipped" in proc.stdout and "shape.npz" in proc.stdout
    d = load(out)
    N = check_training_file(d, 24)
    assert N == windows(200, 60) + windows(400, 120)
    assert str(d["skeleton"]) == "smpl24" and float(d["fps"]) == 30.0
    pos = d["positions"]
    # Z up was turned into Y up: heads above feet, walking forward (+Z after canonicalisation)
    assert (pos[:, :, 15, 1] - pos[:, :, 10, 1]).min() > 1.2
    assert (pos[:, -1, 0, 2] - pos[:, 0, 0, 2]).min() > 1.0
    assert sorted(np.unique(d["split"])) == [0, 1]  # 2 clips, half to test
    info = run("info", out).stdout
    assert f"{N} windows" in info and "skeleton smpl24" in info


# ---------------- humanml3d ----------------

def test_prepare_humanml3d(tmp_path):
    root = tmp_path / "HumanML3D"
    (root / "new_joints").mkdir(parents=True)
    base = vmdm.fk(np.zeros((1, 24, 3)), np.zeros((1, 3)))[0, :22]
    base[:, 1] -= base[:, 1].min()
    lengths = {"000001": 100, "000002": 81, "M000001": 100, "000003": 30, "000004": 70}  # 000004: no label
    for name, frames in lengths.items():
        t = np.arange(frames) / 20.0
        p = np.repeat(base[None], frames, 0).astype(np.float32)
        p[:, :, 2] += 1.1 * t[:, None]
        np.save(root / "new_joints" / f"{name}.npy", p)
    (root / "labels.json").write_text(json.dumps({"000001": "walk", "M000001": "walk", "000002": {"action": "run"}}))
    out = tmp_path / "hml.npz"
    run("prepare", "--source", "humanml3d", "--input", root, "--out", out, "--labels", root / "labels.json",
        "--fps", 20, "--stride", 8)
    d = load(out)
    N = check_training_file(d, 22, rotations=False)
    assert N == sum(windows(f, 20, 20, stride=8) for f in lengths.values())
    assert list(d["vocab_action"]) == ["none", "run", "walk"]
    assert str(d["skeleton"]) == "humanml22"
    assert np.allclose(d["trans"], d["positions"][:, :, 0])
    skipped = json.loads(str(d["meta"]))["skipped"]
    assert [s["source"].endswith("000003.npy") and "too short" in s["reason"] for s in skipped] == [True]
    assert "position-only" in run("info", out).stdout


# ---------------- humanact12 ----------------

def test_prepare_humanact12(tmp_path):
    from test_datasets import _humanact12_fixture
    pkl = tmp_path / "humanact12poses.pkl"
    _humanact12_fixture(pkl)
    out = tmp_path / "ha12.npz"
    run("prepare", "--source", "humanact12", "--input", tmp_path, "--out", out, "--fps", 20)
    d = load(out)
    N = check_training_file(d, 24)
    assert N == windows(90, 20, 20) + windows(70, 20, 20)
    assert list(d["vocab_action"]) == ["run", "walk"]
    assert (d["positions"][:, :, 15, 1] - d["positions"][:, :, 7, 1]).min() > 1.0


def test_prepare_humanact12_rejects_malicious_pickle(tmp_path):
    from test_datasets import _Evil
    marker = tmp_path / "pwned"
    (tmp_path / "humanact12poses.pkl").write_bytes(pickle.dumps({"poses": [], "y": [_Evil(marker)]}))
    proc = run("prepare", "--source", "humanact12", "--input", tmp_path, "--out", tmp_path / "x.npz", check=False)
    assert proc.returncode != 0 and "refusing" in proc.stderr
    assert not marker.exists()


# ---------------- 100STYLE layout (BVH fixture written here) ----------------

def _bvh_100style(path, frames, fps=60.0):
    """A BVH on 100STYLE's joint names (cm, Y up, facing +Z) walking forward with swinging legs."""
    tree = [  # name, parent, offset
        ("Hips", None, (0, 0, 0)), ("Chest", "Hips", (0, 10, 0)), ("Chest2", "Chest", (0, 10, 0)),
        ("Chest3", "Chest2", (0, 9, 0)), ("Chest4", "Chest3", (0, 9, 0)), ("Neck", "Chest4", (0, 13, 0)),
        ("Head", "Neck", (0, 9, 0)),
    ]
    for side, sx in (("Left", 1), ("Right", -1)):
        tree += [(f"{side}Collar", "Chest4", (3 * sx, 8, 0)), (f"{side}Shoulder", f"{side}Collar", (14 * sx, 0, 0)),
                 (f"{side}Elbow", f"{side}Shoulder", (27 * sx, 0, 0)), (f"{side}Wrist", f"{side}Elbow", (25 * sx, 0, 0))]
        tree += [(f"{side}Hip", "Hips", (9 * sx, -6, 0)), (f"{side}Knee", f"{side}Hip", (0, -42, 0)),
                 (f"{side}Ankle", f"{side}Knee", (0, -41, 0)), (f"{side}Toe", f"{side}Ankle", (0, -7, 13))]
    children = {n: [c for c, p, _ in tree if p == n] for n, _, _ in tree}
    offset = {n: o for n, _, o in tree}
    end = {"Head": (0, 15, 0), "LeftWrist": (8, 0, 0), "RightWrist": (-8, 0, 0), "LeftToe": (0, 0, 5), "RightToe": (0, 0, 5)}
    order, lines = [], ["HIERARCHY"]

    def emit(name, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {offset[name][0]:.4f} {offset[name][1]:.4f} {offset[name][2]:.4f}")
        ch = "Xposition Yposition Zposition Yrotation Xrotation Zrotation" if depth == 0 else "Yrotation Xrotation Zrotation"
        lines.append(f"{pad}  CHANNELS {6 if depth == 0 else 3} {ch}")
        order.append(name)
        for c in children[name]:
            emit(c, depth + 1)
        if name in end:
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {end[name][0]} {end[name][1]} {end[name][2]}",
                          pad + "  }"])
        lines.append(pad + "}")

    emit("Hips", 0)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / fps:.10f}"]
    for f in range(frames):
        t = f / fps
        swing = 30 * math.sin(2 * math.pi * t)
        values = [0.0, 96.0, 120.0 * t, 0, 0, 0]
        for name in order[1:]:
            x = {"LeftHip": swing, "RightHip": -swing, "LeftKnee": max(0, 20 * math.sin(2 * math.pi * t + 1)),
                 "RightKnee": max(0, -20 * math.sin(2 * math.pi * t + 1)), "LeftShoulder": 0, "RightShoulder": 0}.get(name, 0.0)
            z = {"LeftShoulder": -70.0, "RightShoulder": 70.0}.get(name, 0.0)  # arms down
            values += [0.0, x, z]
        lines.append(" ".join(f"{v:.5f}" for v in values))
    path.write_text("\n".join(lines) + "\n")


def test_prepare_100style_layout(tmp_path):
    root = tmp_path / "100STYLE"
    for style, content, frames in (("Neutral", "FW", 300), ("Neutral", "ID", 300), ("Happy", "FW", 200)):
        (root / style).mkdir(parents=True, exist_ok=True)
        _bvh_100style(root / style / f"{style}_{content}.bvh", frames)
    (root / "Frame_Cuts.csv").write_text(
        "STYLE_NAME,BR_START,BR_STOP,FW_START,FW_STOP,ID_START,ID_STOP\n"
        "Happy,N/A,N/A,0,100,N/A,N/A\n"
        "Neutral,,,30,270,N/A,N/A\n")
    out = tmp_path / "style.npz"
    proc = run("prepare", "--source", "100style", "--input", root, "--out", out)
    d = load(out)
    N = check_training_file(d, 24)
    # Neutral_FW cut to [30, 270) = 240 frames at 60 fps; Neutral_ID whole; Happy_FW cut to 100 frames: too short
    assert N == windows(240, 60) + windows(300, 60)
    assert list(d["vocab_style"]) == ["Neutral"] and list(d["vocab_content"]) == ["FW", "ID"]
    assert "Happy_FW.bvh: too short: 50 frames" in proc.stdout
    assert (d["positions"][:, :, 15, 1] - d["positions"][:, :, 10, 1]).min() > 1.0


# ---------------- BVH files vMDM wrote (the smpl preset) ----------------

def _distances(positions):
    """(..., J, 3) -> (..., J, J) distances between joints: the same under any rigid motion."""
    return np.linalg.norm(positions[..., :, None, :] - positions[..., None, :, :], axis=-1)


def test_bvh_written_by_vmdm_comes_back_through_the_smpl_preset(tmp_path):
    F, t = 150, np.arange(150)[:, None]
    rng = np.random.default_rng(3)
    poses = (0.5 * rng.normal(size=72) * np.sin(0.07 * t + 3 * rng.normal(size=72))).reshape(F, 24, 3)
    trans = np.stack([0.2 * np.sin(0.05 * t[:, 0]), 0.9 + 0.05 * np.cos(0.2 * t[:, 0]), 0.02 * t[:, 0]], -1)
    motion = vmdm.Motion(poses=poses, trans=trans, fps=30.0)
    (tmp_path / "clips").mkdir()
    bvh = tmp_path / "clips" / "mine.bvh"
    motion.save_bvh(bvh)
    # vmdm.retarget and `vmdm retarget`: the same joint positions (within 1 mm)
    back = vmdm.retarget(bvh, "smpl")
    assert back.num_frames == F and back.fps == 30.0
    assert np.linalg.norm(back.positions - motion.positions, axis=-1).max() < 1e-3
    run("retarget", "--input", bvh, "--preset", "smpl", "--out", tmp_path / "mine.npz")
    cli = load(tmp_path / "mine.npz")
    assert np.linalg.norm(cli["positions"] - motion.positions, axis=-1).max() < 1e-3
    # `vmdm prepare --source bvh --preset smpl`: windows are canonicalised (turned and moved), so
    # compare what a rigid motion keeps, the distances between all joints, frame by frame
    out = tmp_path / "data.npz"
    run("prepare", "--source", "bvh", "--input", tmp_path / "clips", "--preset", "smpl", "--out", out, "--no-progress")
    d = load(out)
    N, W = d["positions"].shape[:2]
    assert N == windows(F, 30)
    for i in range(N):
        s = int(d["start"][i])
        err = np.abs(_distances(d["positions"][i]) - _distances(motion.positions[s:s + W])).max()
        assert err < 1e-3, (i, s, err)


# ---------------- real data from ../shared (skipped without it) ----------------

def test_prepare_bandai_namco_sample(tmp_path, shared_dir):
    src = shared_dir / "data" / "bandai-namco" / "dataset-1"
    ds = tmp_path / "dataset-1"
    (ds / "data").mkdir(parents=True)
    (ds / "cfg").mkdir()
    for f in ("content_label.txt", "style_label.txt"):
        (ds / "cfg" / f).symlink_to(src / "cfg" / f)
    for stem in ("dataset-1_walk_chimpira_002", "dataset-1_bye_feminine_001", "dataset-1_run_sad_001"):
        for ext in (".bvh", ".json"):
            (ds / "data" / (stem + ext)).symlink_to(src / "data" / (stem + ext))
    out = tmp_path / "bn.npz"
    run("prepare", "--source", "bandai-namco", "--input", tmp_path, "--out", out)
    d = load(out)
    check_training_file(d, 24)
    assert set(d["vocab_content"]) <= {"walk", "bye", "run"} and "walk" in set(d["vocab_content"])
    assert set(d["vocab_style"]) <= {"chimpira", "feminine", "sad"}


def test_prepare_cmu_sample(tmp_path, shared_dir):
    src = shared_dir / "data" / "cmu" / "02"
    (tmp_path / "02").mkdir()
    for f in ("02.asf", "02_01.amc", "02_02.amc"):
        (tmp_path / "02" / f).symlink_to(src / f)
    out = tmp_path / "cmu.npz"
    proc = run("prepare", "--source", "cmu", "--input", tmp_path, "--out", out)
    d = load(out)
    N = check_training_file(d, 24)
    assert N > 0 and float(d["fps"]) == 30.0
    assert not any(k.startswith("vocab_") for k in d)
    assert "2 read" in proc.stdout
