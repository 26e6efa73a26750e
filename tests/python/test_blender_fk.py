"""FK against an independent reference: Blender's own armature evaluation."""
import json
import os

import numpy as np

from conftest import BUILD_PY, ROOT, run_blender


def test_vmdm_imports_inside_blender_and_fk_matches(any_blender, tmp_path):
    out = tmp_path / "fk.json"
    run_blender(any_blender, ROOT / "tests" / "blender" / "fk_reference.py", out)
    data = json.loads(out.read_text())
    assert os.path.realpath(data["module"]).startswith(os.path.realpath(BUILD_PY / "vmdm"))  # the build under test
    b = np.array(data["blender"])
    v = np.array(data["vmdm"])
    assert b.shape == v.shape == (6, 24, 3)
    err = np.abs(b - v).max()
    print(f"max |Blender - vMDM| joint position error: {err:.2e} m")
    assert err <= 1e-5
    # The poses are far from rest, so the comparison is not trivial.
    assert np.abs(b[1:] - b[0]).max() > 0.3
