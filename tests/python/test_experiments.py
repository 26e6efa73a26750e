"""scripts/experiments.py --scale ci: the whole experiment pipeline end to end (tiny budget)."""
import json
import subprocess

from conftest import ROOT


def test_ci_scale_pipeline_fills_every_cell_and_resumes(shared_dir, tmp_path):
    cmd = ["/usr/bin/python3", str(ROOT / "scripts" / "experiments.py"), "--scale", "ci", "--out", str(tmp_path),
           "--runs", str(tmp_path / "cache"), "--shared", str(shared_dir), "--jobs", "2",
           "--markdown", str(tmp_path / "md" / "results.md")]
    (tmp_path / "md").mkdir()
    (tmp_path / "discussion.md").write_text("## Discussion\nhand-written text")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    by = {r["cell"]: r for r in rows}
    # Table 1 + jp_v_nogeo, (a) two more weightings, (b) lambda 0.1, three second training seeds,
    # and (c) x0 under (a)'s best weighting when that is not the paper's.
    table1 = {f"{rep}_{obj}" for rep in ("jp", "rp6jr", "rpqjr", "rpajr", "rpejr", "rpmjr") for obj in ("x0", "v")}
    assert table1 | {"jp_v_nogeo", "jp_v_minsnr", "jp_v_none", "jp_v_lambda0.1"} <= set(by)
    seeds = [c for c in by if c.endswith("_seed1")]
    assert len(seeds) == 3 and all(c[:-6] in table1 and by[c]["train_seed"] == 1 for c in seeds)
    best3 = sorted(table1, key=lambda c: by[c]["model"]["fid"])[:3]
    assert sorted(c[:-6] for c in seeds) == sorted(best3)
    assert len(rows) == len(set(by)) and len(rows) in (19, 20)
    assert by["jp_v_minsnr"]["weighting"] == "min-snr" and by["jp_v_lambda0.1"]["lambda"] == 0.1
    for c in ("jp_v", "jp_v_minsnr", "jp_v_none"):  # (a): every sampler of the sweep
        assert set(by[c]["samplers"]) == {"ddim8", "ddpm1000"}
        assert all(m["fid"] > 0 for m in by[c]["samplers"].values())
    assert "samplers" not in by["rpmjr_x0"]
    for r in rows:  # real numbers from real runs: the floor beats an untrained model, times are measured
        assert r["floor"]["fid"] < r["model"]["fid"] and r["steps_per_s"] > 0 and r["train_seconds"] > 0
    assert {r["cores"] for r in rows} == {1}  # --jobs 2: each training pinned to one core
    assert not (tmp_path / "runs").exists() and (tmp_path / "cache" / "jp_v" / "checkpoint.pt").exists()
    md = (tmp_path / "md" / "results.md").read_text()
    assert "](../fig2_smoothness.png)" in md and md.rstrip().endswith("hand-written text")
    table1_md = md.split("## Table 1")[1].split("\n## ")[0]
    assert table1_md.count("| vMDM (v) |") == 6 and table1_md.count("| MDM (x0) |") == 6
    for heading in ("Experiment (a)", "Experiment (b)", "Training seeds", "| 0 (w/o L_g) |", "| min-snr |"):
        assert heading in md
    assert "In progress" not in md
    for fig in ("fig2_smoothness.png", "fig3_heatmaps.png", "fig7_pelvis.png"):
        assert (tmp_path / fig).stat().st_size > 5000
    # Resuming skips every cell; without the runs folder (a new machine) the rows alone rewrite the tables.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and again.stdout.count("done before, skipped") == len(rows)
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == len(rows)
    subprocess.run(["rm", "-rf", str(tmp_path / "cache")], check=True)
    (tmp_path / "md" / "results.md").unlink()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert (tmp_path / "md" / "results.md").read_text() == md
    (tmp_path / "md" / "results.md").unlink()  # --tables-only: the markdown from the rows, nothing run
    only = subprocess.run(cmd + ["--tables-only", "--evaluator", str(tmp_path / "evaluator.pt")], capture_output=True,
                          text=True, timeout=300)
    assert only.returncode == 0 and "done before" not in only.stdout, only.stderr[-2000:]
    assert (tmp_path / "md" / "results.md").read_text().split("Command:")[0] == md.split("Command:")[0]
