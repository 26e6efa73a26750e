"""`vmdm train --ema-also` keeps further weight averages in one run (a decay sweep without retraining)
and `vmdm export --ema D` writes the one asked for: the samples it gives are those of that average."""
import numpy as np

from conftest import run_vmdm


def _sample(model, out):
    run_vmdm("sample", "--model", model, "--out", out, "--num", 2, "--steps", 5, "--seed", 3, "--no-progress")
    with np.load(out) as f:
        return f["poses"].copy()


def test_export_writes_the_average_asked_for(bandai_data, tmp_path):
    run = tmp_path / "run"
    trained = run_vmdm("train", "--data", bandai_data, "--out", run, "--rep", "rp6jr", "--preset", "tiny", "--batch", "8",
             "--steps", 12, "--ema", "0.9995", "--ema-also", "0.5,0.9", "--no-progress")
    ckpt = run / "checkpoint.pt"
    poses = {}
    for name, extra in [("stored", []), ("main", ["--ema", "0.9995"]), ("half", ["--ema", "0.5"]), ("own", ["--train-weights"])]:
        out = tmp_path / f"{name}.pt"
        printed = run_vmdm("export", "--model", ckpt, "--out", out, *extra).stdout
        if name == "half":
            assert "weight average, decay 0.5" in printed
        info = run_vmdm("info", out).stdout  # the file says which weights it holds
        assert {"stored": "exported as weight average, decay 0.9995", "main": "exported as weight average, decay 0.9995",
                "half": "exported as weight average, decay 0.5", "own": "exported as optimizer weights"}[name] in info, info
        poses[name] = _sample(out, tmp_path / f"{name}.npz")
    # A re-export (e.g. to store a filter sigma) keeps saying which weights the file holds.
    run_vmdm("export", "--model", tmp_path / "own.pt", "--out", tmp_path / "own2.pt", "--smooth", "0.5")
    assert "exported as optimizer weights" in run_vmdm("info", tmp_path / "own2.pt").stdout
    # --ema with the run's own decay is the stored model; the 0.5 average is neither it nor the
    # optimizer's weights (after 12 steps each differs by far more than sampling's float noise).
    np.testing.assert_array_equal(poses["main"], poses["stored"])
    assert np.abs(poses["half"] - poses["stored"]).max() > 1e-3
    assert np.abs(poses["half"] - poses["own"]).max() > 1e-3

    missing = run_vmdm("export", "--model", ckpt, "--out", tmp_path / "x.pt", "--ema", "0.99", check=False)
    assert missing.returncode != 0
    assert "no weight average with decay 0.99" in missing.stderr
    assert "0.9995 (the stored model), 0.5, 0.9" in missing.stderr
    assert not (tmp_path / "x.pt").exists()

    # 12 steps: the warm-up caps 0.9, 0.9995 (and any decay above (1 + 12) / (10 + 12)); the run says so
    assert "the EMA decay 0.9 takes effect only from step 80" in trained.stderr
    assert "the EMA decay 0.5 takes" not in trained.stderr

    refused = run_vmdm("train", "--data", bandai_data, "--out", tmp_path / "bad", "--rep", "rp6jr", "--preset", "tiny",
                       "--steps", 1, "--ema-also", "1.5", check=False)
    assert refused.returncode != 0 and "--ema-also" in refused.stderr
