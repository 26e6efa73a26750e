"""Work is never lost (issue 13): writes to a full disk, and an interrupted batch bake.

Disk full: a tiny tmpfs is mounted by the test (skipped, with the reason, where mount is not
permitted). A previous version of the file is written first, the disk is filled, the write is tried
again: it must fail with a message naming the file and saying there is no space, exit non-zero,
leave the previous file byte for byte and leave no temporary file behind.
"""
import contextlib
import errno
import os
import pickle
import signal
import subprocess
import time

import numpy as np
import pytest

from conftest import BUILD_PY, ROOT, VMDM, run_vmdm

MODEL = ROOT / "models" / "default.pt"
BATCH_BAKE = ROOT / "scripts" / "batch_bake.py"


# --- helpers ----------------------------------------------------------------------------------
@contextlib.contextmanager
def _tiny_fs(tmp_path, size="16m"):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("SKIPPED: mounting a tmpfs needs root")
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"SKIPPED: cannot mount a tmpfs here ({p.stderr.strip() or p.returncode})")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(mnt, leave=16 << 10):
    """Fills the file system of ``mnt`` and then frees ``leave`` bytes, so a write starts but cannot finish."""
    filler = mnt / "filler"
    with open(filler, "wb", buffering=0) as f:
        for chunk in (1 << 20, 4 << 10, 1):
            try:
                while True:
                    f.write(b"\0" * chunk)
            except OSError as e:
                assert e.errno == errno.ENOSPC, e
    os.truncate(filler, max(0, os.path.getsize(filler) - leave))
    st = os.statvfs(mnt)
    assert st.f_bavail * st.f_frsize <= leave + (64 << 10), "the tmpfs did not fill"
    return filler


def _listing(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def _assert_clean_failure(proc, target, before_bytes, mnt, before_listing):
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, f"the write to a full disk 'succeeded':\n{out[-3000:]}"
    assert str(target) in out, f"the error does not name {target}:\n{out[-3000:]}"
    assert "no space left on device" in out.lower(), f"the error does not say the disk is full:\n{out[-3000:]}"
    assert target.read_bytes() == before_bytes, f"{target} was changed by the failed write"
    assert _listing(mnt) == before_listing, f"files left behind: {set(_listing(mnt)) ^ set(before_listing)}"


def _humanact12_pickle(path, clips=3, frames=80):
    import vmdm
    rng = np.random.default_rng(2)
    poses, joints = [], []
    for i in range(clips):
        t = np.arange(frames) / 20.0
        p = rng.normal(0, 0.05, (frames, 24, 3))
        p[:, 1, 0] += 0.5 * np.sin(2 * np.pi * t)
        p[:, 2, 0] -= 0.5 * np.sin(2 * np.pi * t)
        trans = np.stack([0.1 * t, np.full(frames, 0.9), 0.8 * t], -1)
        poses.append(p.reshape(frames, 72))
        joints.append(vmdm.fk(p, trans))
    with open(path, "wb") as f:
        pickle.dump({"poses": poses, "joints3D": joints, "y": [np.int64(i % 12) for i in range(clips)]}, f, protocol=4)


def _need_cli():
    if not VMDM.exists():
        pytest.skip(f"SKIPPED: {VMDM} is not built")


@pytest.fixture(scope="module")
def motions_npz(tmp_path_factory):
    """A small prepared training set (HumanAct12 fixture through vmdm prepare)."""
    _need_cli()
    d = tmp_path_factory.mktemp("reliability_data")
    _humanact12_pickle(d / "humanact12poses.pkl")
    run_vmdm("prepare", "--source", "humanact12", "--input", d / "humanact12poses.pkl", "--out", d / "data.npz",
             "--no-progress", "--python", "/usr/bin/python3")
    return d


# --- disk full ----------------------------------------------------------------------------------
def test_disk_full_npz_from_the_cli(tmp_path, motions_npz):
    with _tiny_fs(tmp_path) as mnt:
        target = mnt / "x.npz"
        args = ("prepare", "--source", "humanact12", "--input", motions_npz / "humanact12poses.pkl",
                "--out", target, "--no-progress", "--python", "/usr/bin/python3")
        run_vmdm(*args)
        before = target.read_bytes()
        assert len(before) > 64 << 10
        _fill(mnt)
        listing = _listing(mnt)
        proc = run_vmdm(*args, check=False)
        _assert_clean_failure(proc, target, before, mnt, listing)


def test_disk_full_training_checkpoint(tmp_path, motions_npz):
    with _tiny_fs(tmp_path, size="64m") as mnt:
        run = mnt / "run"
        common = ("train", "--data", motions_npz / "data.npz", "--out", run, "--rep", "rp6jr", "--preset", "tiny",
                  "--batch", "4", "--checkpoint-every", "1", "--no-progress")
        run_vmdm(*common, "--steps", "2")
        target = run / "checkpoint.pt"
        before = target.read_bytes()
        _fill(mnt)
        listing = _listing(mnt)
        proc = run_vmdm(*common, "--steps", "4", "--resume", check=False)
        _assert_clean_failure(proc, target, before, mnt, listing)


def test_loss_plot_in_a_run_folder_named_with_a_quote_and_a_space(tmp_path, motions_npz):
    """The plot helper is started with an argument vector, not a shell string: any folder name works."""
    pytest.importorskip("matplotlib")
    run = tmp_path / "Bob's run" / "it's here"
    run_vmdm("train", "--data", motions_npz / "data.npz", "--out", run, "--rep", "rp6jr", "--preset", "tiny",
             "--batch", "4", "--steps", "2", "--no-progress")
    png = run / "loss.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _blender_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(BUILD_PY), str(ROOT / "addon"), env.get("PYTHONPATH", "")])
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _batch_bake(blender, out, *args, check=True, timeout=600):
    cmd = blender.command(BATCH_BAKE, "--model", MODEL, "--out", out, "--format", "fbx", "--steps", 2, *args)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_blender_env())
    if check and proc.returncode != 0:
        raise AssertionError(f"batch_bake failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def _need_model():
    if not MODEL.exists():
        pytest.skip(f"SKIPPED: {MODEL} not found")
    if not (BUILD_PY / "vmdm").is_dir():
        pytest.skip("SKIPPED: the vmdm Python module is not built")


def test_disk_full_fbx_export_from_blender(tmp_path, blender):
    _need_model()
    with _tiny_fs(tmp_path, size="8m") as mnt:
        _batch_bake(blender, mnt, "--num", "1", "--seed", "7")
        [target] = [mnt / n for n in os.listdir(mnt) if n.endswith(".fbx")]
        before = target.read_bytes()
        assert before.startswith(b"Kaydara FBX Binary")
        _fill(mnt)
        listing = _listing(mnt)
        proc = _batch_bake(blender, mnt, "--num", "1", "--seed", "7", "--overwrite", check=False)
        _assert_clean_failure(proc, target, before, mnt, listing)
        assert "1 failed" in proc.stdout


# --- batch baking: kill, rerun, no overwrite --------------------------------------------------------
def _fbx_files(d):
    return sorted(n for n in os.listdir(d) if n.endswith(".fbx") and not n.startswith("."))


def test_batch_bake_killed_midway_resumes_without_redoing(tmp_path, blender):
    _need_model()
    out = tmp_path / "out"
    out.mkdir()
    num = 6
    # A user's own file at the name of motion 4 (seed 0, row 4): it must survive every run without --overwrite.
    def name_of(row):  # scripts/batch_bake.py's name of motion `row` of seed 0 without labels (bake.action_name)
        return "vmdm_seed0.fbx" if row == 0 else f"vmdm_seed0_v{row}.fbx"
    user_name = name_of(4)
    user_file = out / user_name
    user_file.write_bytes(b"my own file, not a vMDM bake\n")

    cmd = blender.command(BATCH_BAKE, "--model", MODEL, "--out", out, "--format", "fbx", "--steps", 2, "--num", num)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_blender_env(),
                            start_new_session=True)
    deadline = time.monotonic() + 300
    try:
        while len([n for n in _fbx_files(out) if n != user_name]) < 2:
            assert proc.poll() is None, "batch_bake ended before it could be killed"
            assert time.monotonic() < deadline, "batch_bake made no files in 300 s"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = [n for n in _fbx_files(out) if n != user_name]
    assert 2 <= len(done) < num - 1, f"the kill came too late to test a resume: {done}"
    for n in done:  # what exists is whole
        data = (out / n).read_bytes()
        assert data.startswith(b"Kaydara FBX Binary") and len(data) > 10_000, n
    # A temporary file as a writer killed mid-write leaves it (pid 2**22+1 does not exist), for a motion not done.
    names_all = [name_of(r) for r in range(num)]
    missing = [n for n in names_all if n not in done and n != user_name]
    stale = out / f".{missing[0][:-4]}.tmp-{2 ** 22 + 1}-0.fbx"
    stale.write_bytes(b"Kaydara FBX Binary  \0half")
    finished = {n: ((out / n).read_bytes(), (out / n).stat().st_mtime_ns) for n in done}
    user_before = (user_file.read_bytes(), user_file.stat().st_mtime_ns)

    rerun = _batch_bake(blender, out, "--num", num)
    assert f"{len(missing)} written, {len(done) + 1} skipped" in rerun.stdout, rerun.stdout[-2000:]
    assert "removed 1 temporary file" in rerun.stdout, rerun.stdout[-2000:]
    assert sorted(_fbx_files(out)) == sorted(names_all), _fbx_files(out)
    assert sorted(os.listdir(out)) == sorted(names_all), f"left behind: {set(os.listdir(out)) - set(names_all)}"
    for n, (data, mtime) in finished.items():
        assert (out / n).read_bytes() == data and (out / n).stat().st_mtime_ns == mtime, f"{n} was redone"
    assert (user_file.read_bytes(), user_file.stat().st_mtime_ns) == user_before, "the user's file was overwritten"
    for n in missing:
        assert (out / n).read_bytes().startswith(b"Kaydara FBX Binary"), n

    # --overwrite (one motion) replaces the user's file with a bake.
    _batch_bake(blender, out, "--num", "5", "--overwrite")
    assert user_file.read_bytes().startswith(b"Kaydara FBX Binary")
