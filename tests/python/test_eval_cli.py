"""End to end on a tiny setup: vmdm prepare -> train -> train-evaluator -> eval; the metric bindings."""
import json
import re

import numpy as np
import pytest

from conftest import VMDM, run_vmdm
from vmdm import _core

run = run_vmdm


@pytest.fixture(scope="module")
def setup(bandai_data, tiny_model, tmp_path_factory):
    """(folder with data.npz, run/checkpoint.pt and eval.pt, the train-evaluator output)."""
    d = tmp_path_factory.mktemp("eval")
    (d / "data.npz").symlink_to(bandai_data)
    (d / "run").symlink_to(tiny_model.parent, target_is_directory=True)
    p = run("train-evaluator", "--data", d / "data.npz", "--out", d / "eval.pt", "--steps", "120", "--eval-every", "60")
    return d, p


def test_train_evaluator_reports_accuracy_against_chance(setup):
    d, p = setup
    assert (d / "eval.pt").stat().st_size > 10000
    assert not (d / "eval.pt.tmp").exists()
    # one head per label field, each with its accuracy against chance
    assert re.search(r"content\s+16 classes, accuracy: train", p.stdout), p.stdout
    assert re.search(r"style\s+15 classes, accuracy: train", p.stdout), p.stdout
    assert "chance: uniform 0.062" in p.stdout
    assert len(re.findall(r"^step +\d+ .*content train .* style train", p.stderr, re.M)) == 2  # steps 60 and 120
    test_acc = float(re.search(r"test (\d\.\d+) \(chance", p.stdout).group(1))
    assert test_acc > 0.2  # far above the 1/16 of chance even after 120 steps


def test_evaluator_classifies_windows_from_python(setup, bandai_data):
    """vmdm.load_evaluator: the network of `vmdm eval` as a classifier, as accurate on the test split
    as train-evaluator reported; bad input names the expected form."""
    import vmdm

    d, p = setup
    e = vmdm.load_evaluator(d / "eval.pt")
    assert set(e.heads) == {"content", "style"} and len(e.heads["content"]) == 16 and e.window == 64
    z = np.load(bandai_data)
    test = np.where(z["split"] == 1)[0]
    got = e.classify(z["positions"][test])
    truth = [str(z["vocab_content"][i]) for i in z["label_content"][test]]
    acc = np.mean([a == b for a, b in zip(got["content"], truth)])
    reported = float(re.search(r"content\s+16 classes, accuracy: train [\d.]+, test (\d\.\d+)", p.stdout).group(1))
    assert abs(acc - reported) < 0.02, (acc, reported)
    with pytest.raises(ValueError, match=r"\(N, 64, 24, 3\)"):
        e.classify(np.zeros((2, 10, 24, 3)))
    (d / "bad.pt").write_bytes(b"not an evaluator" * 100)
    with pytest.raises(ValueError, match="bad.pt"):
        vmdm.load_evaluator(d / "bad.pt")


def test_eval_prints_the_table_and_writes_json_with_the_floor(setup):
    d, _ = setup
    out = d / "report.json"
    p = run("eval", "--model", d / "run" / "checkpoint.pt", "--evaluator", d / "eval.pt", "--data", d / "data.npz",
            "--num", "16", "--steps", "4", "--seed", "5", "--kid-subsets", "5", "--json", out, "--no-progress")
    for text in ("FID", "KID", "precision", "recall", "diversity", "smoothness", "foot skating",
                 "skate ratio", "low-foot speed", "recognition acc. content", "recognition acc. style",
                 "real floor", "ddim 4 steps"):
        assert text in p.stdout, text
    r = json.loads(out.read_text())
    assert r["format"] == "vmdm.eval"
    s = r["settings"]
    assert (s["num"], s["sampler"], s["steps"], s["sample_seed"]) == (16, "ddim", 4, 5)
    assert s["model_representation"] == "rp6jr" and s["command"].startswith(str(VMDM))
    assert (s["foot_lock"], s["lock_contacts"]) == (False, "none")
    assert sum(g["count"] for g in s["label_groups"]) == 16
    for col in ("model", "real"):
        for key in ("fid", "kid", "precision", "recall", "diversity", "smoothness", "foot_skating", "skate_ratio",
                    "low_foot_speed", "accuracy"):
            assert isinstance(r[col][key], float), (col, key)
        assert set(r[col]["accuracy_by_head"]) == {"content", "style"}
    # Twelve training steps give noise, far from the data; real training windows are much closer.
    assert r["model"]["fid"] > r["real"]["fid"]
    heads = r["evaluator"]["train"]["heads"]
    assert r["real"]["accuracy"] == pytest.approx(heads[0]["test_accuracy"])
    assert r["real"]["accuracy_by_head"]["style"] == pytest.approx(heads[1]["test_accuracy"])
    assert r["reference"]["count"] == s["test_windows"]


def test_eval_chunks_share_no_noise_and_report_per_label(setup):
    """Motion i of `vmdm eval` draws the noise of (seed, i) whatever the chunk size, so --batch 3 and
    --batch 16 score the very same motions (with "chunk c uses seed + c" they did not); and the
    report breaks the scores down by content label, generated against the test split."""
    d, _ = setup
    reports = []
    for batch in ("3", "16"):
        out = d / f"chunks_{batch}.json"
        p = run("eval", "--model", d / "run" / "checkpoint.pt", "--evaluator", d / "eval.pt", "--data", d / "data.npz",
                "--num", "16", "--steps", "3", "--seed", "5", "--batch", batch, "--json", out, "--no-progress")
        reports.append(json.loads(out.read_text()))
    a, b = reports
    for key in ("fid", "kid", "diversity", "smoothness", "foot_skating", "accuracy"):
        assert a["model"][key] == pytest.approx(b["model"][key], rel=1e-6, abs=1e-9), key
    p = run("eval", "--model", d / "run" / "checkpoint.pt", "--evaluator", d / "eval.pt", "--data", d / "data.npz",
            "--num", "16", "--steps", "3", "--seed", "6", "--json", d / "seed6.json", "--no-progress")
    assert json.loads((d / "seed6.json").read_text())["model"]["fid"] != pytest.approx(a["model"]["fid"], rel=1e-6)
    # the per-label breakdown
    by = a["by_label"]
    assert by["field"] == "content"
    rows = {r["label"]: r for r in by["labels"]}
    assert sum(r["model"]["count"] for r in rows.values()) == 16
    assert sum(r["real"]["count"] for r in rows.values()) == a["settings"]["test_windows"]
    for r in rows.values():
        for col in ("model", "real"):
            if r[col]["count"]:
                assert r[col]["pelvis_speed_p90"] >= r[col]["pelvis_speed_p50"] >= 0
                assert r[col]["foot_skating"] >= 0
    walk = rows["walk"]["real"]
    assert walk["count"] > 0 and walk["pelvis_speed_p50"] > 0.5  # real walks travel
    assert "by content" in p.stdout and "pelvis p90" in p.stdout and "walk" in p.stdout


def test_stance_drift_and_pelvis_speed_bindings():
    """stance_drift: a toe in contact that slides along with the pelvis drifts forward at its speed;
    one that slides backwards drifts negatively; pelvis_speed is the mean horizontal speed."""
    F = 30
    p = np.zeros((1, F, 24, 3))
    t = np.arange(F) / 30.0
    p[0, :, 0, 2] = 1.0 * t          # pelvis 1 m/s forward (+z)
    p[0, :, 0, 1] = 0.9
    p[0, :, [7, 8], 1] = 0.08
    p[0, :, 10, 2] = 0.3 * t         # left toe on the floor, sliding forward 0.3 m/s
    p[0, :, 11, 2] = -0.2 * t        # right toe on the floor, sliding back 0.2 m/s
    r = _core.stance_drift(p, fps=30.0)
    assert r["events"] == 2 * (F - 1) and r["forward"] == pytest.approx(0.05)
    np.testing.assert_allclose(_core.pelvis_speed(p, fps=30.0), [1.0])
    p[0, :, 0, 2] = 0.0  # a pelvis standing still gives no direction: no events
    assert _core.stance_drift(p, fps=30.0)["events"] == 0
    with pytest.raises(ValueError, match="J >= 12"):
        _core.stance_drift(np.zeros((1, 10, 5, 3)), fps=30.0)


def test_eval_report_goes_through_the_atomic_writer(setup):
    """A leftover REPORT.json.tmp (here a folder, which no fixed temp name can get past) does not stop
    the report: the temp file is uniquely named, and none is left behind."""
    d, _ = setup
    out = d / "atomic.json"
    (d / "atomic.json.tmp").mkdir()
    run("eval", "--model", d / "run" / "checkpoint.pt", "--evaluator", d / "eval.pt", "--data", d / "data.npz",
        "--num", "16", "--steps", "2", "--json", out, "--no-progress")
    assert json.loads(out.read_text())["format"] == "vmdm.eval"
    assert sorted(p.name for p in d.glob("atomic.json*")) == ["atomic.json", "atomic.json.tmp"]


def test_eval_errors_are_clear(setup):
    d, _ = setup
    # A model checkpoint where the evaluator belongs.
    p = run("eval", "--model", d / "run" / "checkpoint.pt", "--evaluator", d / "run" / "checkpoint.pt",
            "--data", d / "data.npz", "--num", "4", check=False)
    assert p.returncode != 0 and "not a vMDM evaluator" in p.stderr and "train-evaluator" in p.stderr
    p = run("train-evaluator", "--data", d / "data.npz", "--out", d / "x.pt", "--field", "mood", check=False)
    assert p.returncode != 0 and "no label field 'mood'" in p.stderr and "content" in p.stderr


def test_metric_bindings_on_numpy():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 8))
    assert abs(_core.fid(x, x)) < 1e-8
    # Shifted by 1 in every dimension: FID = |shift|^2 = 8 (same covariance).
    assert _core.fid(x, x + 1.0) == pytest.approx(8.0, rel=1e-9)
    kid, kid_std = _core.kid(x, x + 1.0)
    assert kid > 0.5 and kid_std == 0.0
    assert _core.kid(x, x + 1.0, subsets=10, subset_size=100, seed=1)[1] > 0
    assert _core.precision_recall(x, x) == (1.0, 1.0)
    assert _core.precision_recall(x, x + 100.0, k=3) == (0.0, 0.0)
    d = 64
    assert _core.diversity(rng.standard_normal((2000, d))) == pytest.approx(np.sqrt(2 * d), rel=0.04)
    feet = np.zeros((1, 10, 24, 3))
    feet[..., 0] = np.arange(10)[None, :, None] * 0.02  # every joint slides 2 cm per frame on the floor
    r = _core.foot_skating(feet, fps=30.0)
    assert r["speed"] == pytest.approx(0.6) and r["contact_fraction"] == 1.0 and r["ratio"] == 1.0
    assert _core.foot_skating(feet, fps=30.0, skate_speed=0.7)["ratio"] == 0.0
    feet[:, 1::2, 10, 1] = 0.03  # the left toe bobs 3 cm every other frame: low but not still, so not a contact
    r = _core.foot_skating(feet, fps=30.0)
    assert r["contact_fraction"] == pytest.approx(0.5) and r["speed"] == pytest.approx(0.6)
    low = _core.low_foot_speed(feet, fps=30.0)  # the earlier measure still counts it
    assert low["low_fraction"] == 1.0 and low["speed"] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="feature sizes differ"):
        _core.fid(x, x[:, :3])
    with pytest.raises(ValueError, match="J >= 12"):
        _core.foot_skating(np.zeros((1, 10, 5, 3)), fps=30.0)
