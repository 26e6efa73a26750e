"""scripts/experiments.py --scale ci: the whole experiment pipeline end to end (tiny budget)."""
import json
import subprocess

from conftest import ROOT


def test_ci_scale_pipeline_fills_every_cell_and_resumes(shared_dir, tmp_path):
    cmd = ["/usr/bin/python3", str(ROOT / "scripts" / "experiments.py"), "--scale", "ci", "--out", str(tmp_path),
           "--shared", str(shared_dir), "--jobs", "2", "--markdown", str(tmp_path / "md" / "results.md")]
    (tmp_path / "md").mkdir()
    (tmp_path / "discussion.md").write_text("## Discussion\nhand-written text")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    cells = {r["cell"] for r in rows}
    assert len(rows) == 13 and {"jp_v", "jp_x0", "rp6jr_v", "rpmjr_x0", "jp_v_nogeo"} <= cells
    for r in rows:  # real numbers from real runs: the floor beats an untrained model, times are measured
        assert r["floor"]["fid"] < r["model"]["fid"] and r["steps_per_s"] > 0 and r["train_seconds"] > 0
    assert {r["cores"] for r in rows} == {1}  # --jobs 2: each training pinned to one core
    md = (tmp_path / "md" / "results.md").read_text()
    assert "](../fig2_smoothness.png)" in md and md.rstrip().endswith("hand-written text")
    assert md.count("| vMDM (v) |") == 6 and md.count("| MDM (x0) |") == 6 and "w/o L_g" in md
    for fig in ("fig2_smoothness.png", "fig3_heatmaps.png", "fig7_pelvis.png"):
        assert (tmp_path / fig).stat().st_size > 5000
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and again.stdout.count("done before, skipped") == 13
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 13
