"""The Python face of the geometry core: names, shapes, dtypes, errors (SPEC §7)."""
import math

import numpy as np
import pytest

import vmdm

FORMATS = vmdm.ROTATION_FORMATS
SHAPES = {"axis_angle": (3,), "quaternion": (4,), "rotation_6d": (6,), "matrix": (3, 3), "euler_xyz": (3,)}


def random_matrices(n=50, seed=0):
    rng = np.random.default_rng(seed)
    aa = rng.normal(size=(n, 3))
    aa *= (rng.uniform(0, math.pi, size=(n, 1)) / np.linalg.norm(aa, axis=1, keepdims=True))
    aa[0] = 0
    aa[1] = [math.pi - 1e-4, 0, 0]
    return vmdm.axis_angle_to_matrix(aa)


@pytest.mark.parametrize("src", FORMATS)
@pytest.mark.parametrize("dst", FORMATS)
def test_every_named_conversion_exists_and_round_trips(src, dst):
    M = random_matrices()
    x = vmdm.convert_rotation(M, "matrix", src)
    assert x.shape == (50,) + SHAPES[src]
    if src != dst:
        fn = getattr(vmdm, f"{src}_to_{dst}")
        y = fn(x)
        assert y.shape == (50,) + SHAPES[dst]
        np.testing.assert_allclose(vmdm.convert_rotation(y, dst, "matrix"), M, atol=1e-6)


def test_batch_shapes_and_dtypes_are_kept():
    x = np.zeros((2, 3, 4, 3), dtype=np.float32)
    R = vmdm.axis_angle_to_matrix(x)
    assert R.shape == (2, 3, 4, 3, 3) and R.dtype == np.float32
    assert vmdm.axis_angle_to_quaternion(np.zeros(3)).shape == (4,)
    assert vmdm.axis_angle_to_matrix(np.zeros(3, dtype=np.float64)).dtype == np.float64


def test_wrong_shapes_and_dtypes_raise_value_error_with_expected_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\).*\(5, 4\)"):
        vmdm.axis_angle_to_matrix(np.zeros((5, 4)))
    with pytest.raises(ValueError, match="float32 or float64"):
        vmdm.quaternion_to_matrix(np.zeros((2, 4), dtype=np.complex64))
    with pytest.raises(TypeError, match="float32 or float64"):  # strings are the wrong type, not a bad value
        vmdm.matrix_to_quaternion(np.array([["a"] * 3] * 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., J, 3\)|24, 3"):
        vmdm.fk(np.zeros((10, 22, 3)), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="trans"):
        vmdm.fk(np.zeros((10, 24, 3)), np.zeros((9, 3)))
    with pytest.raises(ValueError, match="unknown representation"):
        vmdm.encode("6d", np.zeros((4, 24, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="150"):
        vmdm.decode("rp6jr", np.zeros((4, 149)))


def test_fk_shapes_and_rest_pose():
    skel = vmdm.skeleton()
    p, G = vmdm.fk(np.zeros((3, 24, 3)), np.tile(skel.rest_joints[0], (3, 1)), return_rotations=True)
    assert p.shape == (3, 24, 3) and G.shape == (3, 24, 3, 3)
    np.testing.assert_allclose(p[1], skel.rest_joints, atol=1e-12)
    assert skel.index("left_foot") == 10 and vmdm.FOOT_JOINTS == (7, 8, 10, 11)
    assert vmdm.skeleton("humanml22").num_joints == 22


@pytest.mark.parametrize("rep", ["jp", "rp6jr", "rpqjr", "rpajr", "rpejr", "rpmjr"])
def test_encode_decode_round_trip(rep):
    rng = np.random.default_rng(1)
    poses = rng.normal(size=(2, 32, 24, 3)) * 0.8
    trans = rng.normal(size=(2, 32, 3))
    c_poses, c_trans = vmdm.canonicalize(poses, trans)
    f = vmdm.encode(rep, c_poses, c_trans)
    assert f.shape == (2, 32, vmdm.feature_dim(rep))
    d = vmdm.decode(rep, f)
    np.testing.assert_allclose(d["positions"], vmdm.fk(c_poses, c_trans), atol=1e-5)
    assert ("poses" in d) == (rep != "jp")


def test_canonical_window_conventions():
    rng = np.random.default_rng(2)
    poses = rng.normal(size=(16, 24, 3)) * 0.3
    trans = rng.normal(size=(16, 3)) + [4.0, 1.0, -3.0]
    cp, ct = vmdm.canonicalize(poses, trans)
    p = vmdm.fk(cp, ct)
    assert abs(p[0, 0, 0]) < 1e-12 and abs(p[0, 0, 2]) < 1e-12
    assert abs(p[:, list(vmdm.FOOT_JOINTS), 1].min()) < 1e-12
    across = (p[0, 1] - p[0, 2]) + (p[0, 16] - p[0, 17])
    assert abs(across[2]) < 1e-9 and across[0] > 0  # left is +X, so facing +Z


def test_gaussian_smooth_and_smoothness():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(64, 5))
    y = vmdm.gaussian_smooth(x, 2.0)
    assert y.shape == x.shape
    assert vmdm.smoothness(y, 1.0) > vmdm.smoothness(x, 1.0)
    np.testing.assert_array_equal(vmdm.gaussian_smooth(x, 0.0), x)
    np.testing.assert_allclose(vmdm.gaussian_smooth(np.full((20, 2), 3.0), 4.0), 3.0)
    assert vmdm.smoothness(np.arange(30.0).reshape(10, 3), 1.0) == pytest.approx(1.0)


def test_unknown_skeleton_names_are_refused_everywhere():
    positions = np.zeros((2, 24, 3))
    for call in (lambda: vmdm._core.ik(positions, skeleton="mixamo"), lambda: vmdm._core.ik(positions, "SMPL")):
        with pytest.raises(ValueError, match="expected 'smpl24' or 'humanml22'"):
            call()
    # The valid names still work, and give the skeleton they name.
    assert vmdm._core.ik(positions[:, :22], skeleton="humanml22")["poses"].shape[-2] == 22
