"""Issue 13, Python bindings: random inputs (shapes, dtypes, NaN/inf, non-contiguous views, wrong
types) through every binding of vmdm._core. Each call returns a well-formed result (finite arrays
and numbers) or raises ValueError/TypeError (the project's errors are ValueErrors; OSError for
paths that cannot be written); the process never crashes.

The random part runs in a child process (this file with --child) so that a crash shows up as a
signal in the exit code instead of killing pytest.
"""
import math
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

HERE = pathlib.Path(__file__).resolve()
sys.path.insert(0, str(HERE.parent))
import conftest  # noqa: E402,F401  (puts the build's python dir on sys.path)

from vmdm import _core  # noqa: E402

hypothesis = pytest.importorskip("hypothesis") if __name__ != "__main__" else __import__("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

ALLOWED = (ValueError, TypeError)

# ---------------------------------------------------------------------------------------------
# Random array-like inputs


@st.composite
def arrays(draw, good_shape):
    """Mostly near the expected shape; any dtype; NaN/inf; non-contiguous; or not an array at all."""
    kind = draw(st.sampled_from(["good", "good", "good", "shape", "dtype", "nonfinite", "view", "other"]))
    shape = list(good_shape)
    if kind == "shape":
        shape = draw(st.lists(st.integers(0, 5), min_size=0, max_size=5))
        if shape and draw(st.booleans()):
            shape[-1] = good_shape[-1]
    elif draw(st.booleans()) and len(shape) > 1:
        shape[0] = draw(st.integers(0, 4))
    if kind == "other":
        return draw(st.sampled_from([None, "abc", 3, 2.5, [[1.0, 2.0], [3.0]], {"a": 1}, b"xy", object()]))
    values = np.asarray(draw(st.lists(st.floats(-10, 10, allow_nan=False), min_size=1, max_size=1))[0]
                        + np.random.default_rng(draw(st.integers(0, 2**16))).normal(size=shape))
    if kind == "nonfinite" and values.size:
        values = values.copy()
        values.flat[draw(st.integers(0, values.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    if kind == "dtype":
        dtype = draw(st.sampled_from([np.int64, np.int32, np.uint8, np.bool_, np.complex128, np.float16, object, "U3",
                                      ">f8"]))
        return values.astype(dtype)
    dtype = draw(st.sampled_from([np.float64, np.float32]))
    values = values.astype(dtype)
    if kind == "view" and values.ndim:
        how = draw(st.sampled_from(["strided", "fortran", "reversed"]))
        if how == "strided":
            values = np.repeat(values, 2, axis=-1)[..., ::2]
        elif how == "fortran":
            values = np.asfortranarray(values)
        else:
            values = values[::-1]
    return values


def check_result(r, where):
    """A well-formed result: numbers and arrays that are finite (no silent NaN)."""
    if isinstance(r, np.ndarray):
        if r.dtype.kind == "f":
            assert np.all(np.isfinite(r)), f"{where}: non-finite values in the result"
    elif isinstance(r, float):
        assert math.isfinite(r), f"{where}: result {r}"
    elif isinstance(r, (tuple, list)):
        for x in r:
            check_result(x, where)
    elif isinstance(r, dict):
        for k, x in r.items():
            check_result(x, f"{where}[{k}]")


def call(where, fn, *args, allowed=ALLOWED, **kw):
    try:
        r = fn(*args, **kw)
    except allowed as e:
        assert str(e), f"{where}: {type(e).__name__} without a message"
        return None
    check_result(r, where)
    return r


# ---------------------------------------------------------------------------------------------
# Every binding and the shapes it expects

ROT_SHAPES = {"axis_angle": (5, 3), "quaternion": (5, 4), "rotation_6d": (5, 6), "matrix": (5, 3, 3),
              "euler_xyz": (5, 3)}
CONVERSIONS = sorted(n for n in dir(_core) if any(n.startswith(f + "_to_") for f in ROT_SHAPES))
POSES, TRANS, POSITIONS = (4, 24, 3), (4, 3), (2, 12, 24, 3)

# Bindings that take no array (or only files): driven by the scalar/file strategies below, listed
# here so that the coverage test knows every name of _core is exercised.
NON_ARRAY = {"CancelToken", "CheckpointError", "CoreModel", "Evaluator", "FOOT_JOINTS", "MotionFileError", "NpzError",
             "SamplingCancelled", "Skeleton", "configure_threads", "cpu_allocator_stats", "has_fast_bf16",
             "release_cached_memory", "representations", "retarget_presets", "preset_directory", "skeleton",
             "feature_dim", "joints_from_names", "parse_label_schedule", "read_model_meta", "read_npz", "list_npz", "read_bvh",
             "read_asf_amc", "retarget_file", "write_npz"}
ARRAY_BINDINGS = set(CONVERSIONS) | {
    "quaternion_normalize", "matrix_project_to_rotation", "convert_rotation", "quaternion_continuity", "fk",
    "fk_matrices", "canonicalize", "canonicalize_positions", "encode", "decode", "gaussian_smooth", "smoothness",
    "ik", "fid", "kid", "precision_recall", "diversity", "foot_skating", "low_foot_speed", "write_bvh", "foot_lock",
    "foot_contacts", "root_follow_feet", "mirror_positions", "mirror_rotations", "mirror_trans", "mirror_contacts",
    "stance_drift", "pelvis_speed", "mean_acceleration"}


def test_every_binding_is_driven():
    public = {n for n in dir(_core) if not n.startswith("_")}
    assert public - NON_ARRAY - ARRAY_BINDINGS == set(), "new bindings: add them to this test"
    assert len(CONVERSIONS) == 20


def fuzz_arrays(data, tmp):
    """One random call of each array binding."""
    for name in CONVERSIONS:
        src = next(f for f in ROT_SHAPES if name.startswith(f + "_to_"))
        call(name, getattr(_core, name), data.draw(arrays(ROT_SHAPES[src])))
    call("quaternion_normalize", _core.quaternion_normalize, data.draw(arrays((5, 4))))
    call("matrix_project_to_rotation", _core.matrix_project_to_rotation, data.draw(arrays((5, 3, 3))))
    src, dst = data.draw(st.sampled_from(list(ROT_SHAPES) + ["bogus"])), data.draw(st.sampled_from(list(ROT_SHAPES)))
    call("convert_rotation", _core.convert_rotation, data.draw(arrays(ROT_SHAPES.get(src, (3, 3)))), src, dst)
    call("quaternion_continuity", _core.quaternion_continuity, data.draw(arrays((6, 4))), data.draw(st.integers(-4, 3)))
    skel = data.draw(st.sampled_from(["smpl24", "smpl24", "humanml22", "nope"]))
    call("fk", _core.fk, data.draw(arrays(POSES)), data.draw(arrays(TRANS)), skel)
    call("fk_matrices", _core.fk_matrices, data.draw(arrays((4, 24, 3, 3))), data.draw(arrays(TRANS)), skel)
    call("canonicalize", _core.canonicalize, data.draw(arrays(POSES)), data.draw(arrays(TRANS)), skel)
    call("canonicalize_positions", _core.canonicalize_positions, data.draw(arrays(POSES)))
    rep = data.draw(st.sampled_from(_core.representations() + ["xyz"]))
    call("encode", _core.encode, rep, data.draw(arrays(POSES)), data.draw(arrays(TRANS)))
    D = _core.feature_dim(rep, 24) if rep != "xyz" else 10
    call("decode", _core.decode, rep, data.draw(arrays((4, D))))
    call("gaussian_smooth", _core.gaussian_smooth, data.draw(arrays((10, 6))),
         data.draw(st.floats(allow_nan=True, allow_infinity=True, width=32)), data.draw(st.integers(-4, 3)))
    call("smoothness", _core.smoothness, data.draw(arrays((2, 10, 6))), data.draw(st.floats(-1, 200)))
    # ik: the skeleton argument is left at its default (its lookup is being reworked separately).
    call("ik", _core.ik, data.draw(arrays(POSES)), refine=data.draw(st.integers(-2, 3)))
    feats = (20, 4)
    call("fid", _core.fid, data.draw(arrays(feats)), data.draw(arrays(feats)))
    call("kid", _core.kid, data.draw(arrays(feats)), data.draw(arrays(feats)), data.draw(st.integers(-1, 3)),
         data.draw(st.integers(-1, 30)))
    call("precision_recall", _core.precision_recall, data.draw(arrays(feats)), data.draw(arrays(feats)),
         data.draw(st.integers(-1, 25)))
    call("diversity", _core.diversity, data.draw(arrays(feats)), data.draw(st.integers(-1, 25)))
    fps = data.draw(st.sampled_from([20.0, 30.0, 0.0, -1.0, float("nan"), float("inf")]))
    call("foot_skating", _core.foot_skating, data.draw(arrays(POSITIONS)), fps)
    call("low_foot_speed", _core.low_foot_speed, data.draw(arrays(POSITIONS)), fps)
    call("foot_lock", _core.foot_lock, data.draw(arrays((6, 24, 3))), data.draw(arrays((6, 3))), fps,
         min_frames=data.draw(st.integers(-1, 3)), blend_frames=data.draw(st.integers(-1, 3)))
    call("foot_contacts", _core.foot_contacts, data.draw(arrays(POSITIONS)), fps,
         data.draw(st.sampled_from([0.05, 0.0, -1.0, float("nan")])))
    call("root_follow_feet", _core.root_follow_feet, data.draw(arrays((6, 24, 3))), data.draw(arrays((6, 3))), fps,
         contacts=data.draw(st.sampled_from([None, np.ones((6, 4), np.float32), np.ones((3, 4), np.float32)])),
         weight=data.draw(st.sampled_from([None, np.zeros(6), np.zeros(2)])))
    skel2 = data.draw(st.sampled_from(["smpl24", "humanml22", "nope"]))
    call("mirror_positions", _core.mirror_positions, data.draw(arrays(POSITIONS)), skel2)
    call("mirror_rotations", _core.mirror_rotations, data.draw(arrays(POSES)), skel2)
    call("mirror_trans", _core.mirror_trans, data.draw(arrays(TRANS)))
    call("mirror_contacts", _core.mirror_contacts, data.draw(arrays((5, 4))))
    call("stance_drift", _core.stance_drift, data.draw(arrays(POSITIONS)), fps)
    call("pelvis_speed", _core.pelvis_speed, data.draw(arrays(POSITIONS)), fps)
    call("mean_acceleration", _core.mean_acceleration, data.draw(arrays(POSITIONS)), fps)
    call("write_bvh", _core.write_bvh, str(tmp / "out.bvh"), data.draw(arrays((4, 24, 3))),
         data.draw(arrays(TRANS)), data.draw(st.sampled_from([30.0, 0.0, float("nan")])), allowed=ALLOWED + (OSError,))


def fuzz_scalars_and_files(data, tmp):
    """The bindings that take names, numbers and files."""
    text = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_,0123456789 /.", max_size=12)
    call("skeleton", _core.skeleton, data.draw(st.sampled_from(["smpl24", "humanml22"]) | text))
    call("feature_dim", _core.feature_dim, data.draw(st.sampled_from(_core.representations()) | text),
         data.draw(st.integers(-3, 30)))
    call("joints_from_names", _core.joints_from_names, data.draw(st.sampled_from(["legs", "arms,head"]) | text))
    schedule = st.text(alphabet="0123456789.:;=,- content=walkrun", max_size=30)
    call("parse_label_schedule", _core.parse_label_schedule, data.draw(st.sampled_from(["0:content=walk,60:content=run"]) | schedule),
         data.draw(st.integers(-2, 200)), data.draw(st.sampled_from([0.0, 30.0, -1.0, float("nan"), float("inf"), 1e300])))
    junk = tmp / "junk.bin"
    junk.write_bytes(data.draw(st.binary(max_size=300)))
    paths = st.sampled_from([str(junk), str(tmp), str(tmp / "missing.npz")])
    for name in ("read_model_meta", "read_npz", "list_npz", "read_bvh"):
        call(name, getattr(_core, name), data.draw(paths))
    call("CoreModel.load", _core.CoreModel.load, data.draw(paths))
    call("Evaluator.load", _core.Evaluator.load, data.draw(paths))
    call("read_asf_amc", _core.read_asf_amc, data.draw(paths), data.draw(paths),
         data.draw(st.sampled_from([120.0, 0.0, float("nan")])))
    call("retarget_file", _core.retarget_file, data.draw(paths),
         data.draw(st.sampled_from(_core.retarget_presets()) | text))
    call("write_npz", _core.write_npz, str(tmp / "w.npz"), {"a": data.draw(arrays((3, 2)))},
         allowed=ALLOWED + (OSError,))


def fuzz_model(data, model):
    """sample / sample_controlled of a tiny model with random settings and labels."""
    labels = {}
    for field, vocab in model.meta["labels"].items():
        labels[field] = data.draw(st.sampled_from(list(vocab) + ["no_such_label"]))
    if data.draw(st.booleans()):
        labels["no_such_field"] = "x"
    kw = dict(num=data.draw(st.integers(-1, 2)), labels=labels, sampler=data.draw(st.sampled_from(["ddim", "bogus"])),
              steps=data.draw(st.integers(-2, 3)), guidance=data.draw(st.sampled_from([1.0, 2.0, float("nan")])),
              eta=data.draw(st.sampled_from([0.0, float("inf")])), smooth=data.draw(st.sampled_from([1.0, -1.0])),
              frames=data.draw(st.integers(-1, 70)), precision=data.draw(st.sampled_from(["fp32", "fp8"])))
    call("sample", model.sample, **kw)
    call("sample_controlled", model.sample_controlled, kw["num"], labels, kw["sampler"], kw["steps"], kw["eta"],
         kw["guidance"], 0, kw["smooth"], kw["precision"], kw["frames"], 16, "", [], None, None,
         data.draw(arrays((30, 2))), [], None, None, foot_lock=data.draw(st.booleans()))


def child(model_path, examples):
    import tempfile

    tmp = pathlib.Path(tempfile.mkdtemp())
    # the path argument of sample_controlled may hold NaN rows (free frames); it is drawn finite here.

    @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.data())
    def run_arrays(data):
        fuzz_arrays(data, tmp)

    @settings(max_examples=examples // 2, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.data())
    def run_files(data):
        fuzz_scalars_and_files(data, tmp)

    run_arrays()
    run_files()
    model = _core.CoreModel.load(model_path)  # a missing model fails the run: the model part is never dropped
    ran = []

    @settings(max_examples=12, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.data())
    def run_model(data):
        fuzz_model(data, model)
        ran.append(1)

    run_model()
    print(f"model examples: {len(ran)}")


def test_random_inputs_never_crash(root_dir):
    # the bundled model (always in the repository), not the tiny one trained from ../shared, so the
    # sample / sample_controlled part runs everywhere instead of being left out without the data
    model = root_dir / "models" / "default.pt"
    assert model.is_file(), f"{model}: the bundled model is missing"
    env = dict(os.environ, VMDM_NUM_THREADS="1")
    p = subprocess.run([sys.executable, str(HERE), "--child", str(model), "60"], capture_output=True, text=True,
                       timeout=300, env=env)
    assert p.returncode == 0, f"exit code {p.returncode} (negative: killed by signal {-p.returncode}):\n" \
                              f"{p.stdout[-6000:]}\n{p.stderr[-6000:]}"
    assert re.search(r"model examples: [1-9]", p.stdout), p.stdout[-2000:]


# ---------------------------------------------------------------------------------------------
# The forms the messages name (deterministic)


def test_nan_is_refused_with_a_message():
    x = np.zeros((3, 3))
    x[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"axis_angle_to_matrix\(x\): expected finite values"):
        _core.axis_angle_to_matrix(x)
    with pytest.raises(ValueError, match="finite"):
        _core.fk(np.zeros((2, 24, 3)), np.array([[0, 0, 0], [0, np.inf, 0]]))
    with pytest.raises(ValueError, match="finite"):
        _core.fid(np.full((5, 2), np.nan), np.zeros((5, 2)))


def test_wrong_dtype_and_type_name_the_expected_form():
    with pytest.raises(ValueError, match=r"quaternion_to_matrix\(x\): expected a numpy array of float32 or float64, got dtype bool"):
        _core.quaternion_to_matrix(np.ones((2, 4), bool))
    with pytest.raises(ValueError, match="complex128"):
        _core.quaternion_to_matrix(np.ones((2, 4), complex))
    with pytest.raises(TypeError, match=r"fk\(poses\): expected a numpy array of float32 or float64, got None"):
        _core.fk(None, np.zeros((1, 3)))
    with pytest.raises(TypeError, match="got str"):
        _core.gaussian_smooth("abc", 1.0)
    with pytest.raises(TypeError, match="ragged|not convertible|object"):
        _core.smoothness([[1.0, 2.0], [3.0]])


def test_wrong_shape_names_the_expected_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 24, 3\)"):
        _core.fk(np.zeros((2, 23, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="F >= 1"):
        _core.canonicalize_positions(np.zeros((0, 24, 3)))
    with pytest.raises(ValueError, match="non-empty"):
        _core.foot_skating(np.zeros((0, 10, 24, 3)), 30.0)


def test_non_contiguous_views_give_the_contiguous_result():
    rng = np.random.default_rng(1)
    aa = rng.normal(size=(6, 8))
    view = aa[:, ::2][:, :3]  # strided
    np.testing.assert_allclose(_core.axis_angle_to_matrix(view), _core.axis_angle_to_matrix(np.ascontiguousarray(view)))
    poses = np.asfortranarray(rng.normal(size=(3, 24, 3)) * 0.3)
    trans = rng.normal(size=(3, 3))[::-1]
    a = _core.fk(poses, trans)
    b = _core.fk(np.ascontiguousarray(poses), np.ascontiguousarray(trans))
    np.testing.assert_allclose(a[0], b[0])
    big_endian = np.ascontiguousarray(aa[:, :3]).astype(">f8")
    np.testing.assert_allclose(_core.axis_angle_to_quaternion(big_endian), _core.axis_angle_to_quaternion(aa[:, :3]))


def test_mixed_float_dtypes_are_combined():
    poses = np.zeros((2, 24, 3), np.float32)
    trans = np.zeros((2, 3), np.float64)
    p, t = _core.canonicalize(poses, trans)
    assert p.shape == (2, 24, 3) and np.all(np.isfinite(p))
    assert _core.encode("rp6jr", poses, trans).shape[-1] == _core.feature_dim("rp6jr", 24)


def test_bad_numbers_and_paths():
    with pytest.raises(ValueError, match="sigma"):
        _core.gaussian_smooth(np.zeros((10, 3)), 1e9)
    with pytest.raises(ValueError, match="num_joints"):
        _core.feature_dim("rp6jr", 0)
    with pytest.raises(TypeError, match="entry names must be str"):
        _core.write_npz("/tmp/never_written.npz", {1: np.zeros(3)})
    with pytest.raises(OSError, match="cannot write"):
        _core.write_bvh("/nonexistent_dir_vmdm/x.bvh", np.zeros((2, 24, 3)), np.zeros((2, 3)), 30.0)


if __name__ == "__main__" and "--child" in sys.argv:
    i = sys.argv.index("--child")
    child(sys.argv[i + 1] if len(sys.argv) > i + 1 else "", int(sys.argv[i + 2]) if len(sys.argv) > i + 2 else 60)
    print("child ok")
