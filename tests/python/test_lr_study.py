"""scripts/lr_study.py: its segments, resumes, the long cell's continuation, the baseline's probe and the
report, driven through a stand-in CLI (the real trainings take an hour; the script orchestrates them)."""
import json
import os
import subprocess
import textwrap

from conftest import ROOT

# Stands in for `vmdm`: train writes its --steps into the checkpoint and a log line with the probe
# (held-out loss 1 / step) where --heldout-every asks for one; eval's FID falls with the step.
FAKE_CLI = textwrap.dedent('''\
    #!/usr/bin/python3
    import json, pathlib, sys
    argv = sys.argv[1:]
    opt = lambda name: argv[argv.index(name) + 1]
    if argv[0] == "train":
        out = pathlib.Path(opt("--out"))
        if ("--resume" in argv) != (out / "checkpoint.pt").exists():
            sys.exit("resume flag wrong")
        out.mkdir(exist_ok=True)
        step = int(opt("--steps"))
        (out / "checkpoint.pt").write_text(str(step))
        with open(out / "log.jsonl", "a") as f:
            f.write(json.dumps({"step": step, "lr": float(opt("--lr")), "heldout_total": 1.0 / step, "fit_total": 0.5 / step}) + "\\n")
        with open(pathlib.Path(sys.argv[0]).parent / "calls.txt", "a") as f:
            f.write(" ".join(argv) + "\\n")
    elif argv[0] == "eval":
        step = int(pathlib.Path(opt("--model")).read_text())
        side = {"fid": 1e5 / step + int(opt("--seed")), "accuracy_by_head": {"content": 0.5, "style": 0.6}, "diversity": 8.0,
                "recall": 0.5, "foot_skating": 0.07, "acceleration": 4.0}
        pathlib.Path(opt("--json")).write_text(json.dumps({"model": side, "real": {"fid": 2.25}}))
''')


def study(tmp_path, *args):
    cli = tmp_path / "vmdm"
    if not cli.exists():
        cli.write_text(FAKE_CLI)
        cli.chmod(0o755)
    cmd = ["/usr/bin/python3", str(ROOT / "scripts" / "lr_study.py"), "--data", "d.npz", "--evaluator", "e.pt",
           "--out", str(tmp_path / "lr"), "--baseline-eval", str(tmp_path / "size_eval"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=dict(os.environ, VMDM_CLI=str(cli)))


def test_cells_long_continuation_probe_and_report(tmp_path):
    p = study(tmp_path, "--phase", "train", "--cell", "long")
    assert p.returncode != 0 and "train that cell first" in p.stderr
    assert study(tmp_path, "--phase", "train", "--cell", "lr1e-3").returncode == 0
    assert study(tmp_path, "--phase", "train", "--cell", "lr1e-3").returncode == 0  # all there: nothing rerun
    assert study(tmp_path, "--phase", "train", "--cell", "long").returncode == 0
    calls = (tmp_path / "calls.txt").read_text().splitlines()
    assert [c.split("--steps ")[1].split()[0] for c in calls] == ["1000", "2000", "3000", "4000", "6000", "8000", "10000", "14000"]
    assert "--resume" not in calls[0] and all("--resume" in c for c in calls[1:])
    assert all("--lr-decay-from 10000" in c and "--warmup 500" in c for c in calls[3:])
    lr = tmp_path / "lr"
    assert sorted(x.name for x in (lr / "ck_long").iterdir())[0] == "step_10000.pt"
    assert (lr / "ck_long" / "step_14000.pt").read_text() == "14000"
    assert not (lr / "ck_long" / "step_12000.pt").exists()  # the stand-in's segment logs only its last step

    # the baseline's checkpoints: one resumed step each at lr 1e-12 with the probe on
    base = tmp_path / "base"
    base.mkdir()
    for step in (1000, 2000):
        (base / f"step_{step}.pt").write_text(str(step))
    assert study(tmp_path, "--phase", "probe", "--baseline", str(base)).returncode == 0
    probe_calls = (tmp_path / "calls.txt").read_text().splitlines()[len(calls):]
    assert len(probe_calls) == 2 and all("--lr 1e-12" in c and "--heldout-every 1" in c for c in probe_calls)
    assert "--steps 1001" in probe_calls[0]

    assert study(tmp_path, "--phase", "eval", "--cell", "long", "--steps", "14000", "--seeds", "0", "1").returncode == 0
    (tmp_path / "size_eval").mkdir()
    (tmp_path / "size_eval" / "cpu_step1000_s0.json").write_text(json.dumps(
        {"model": {"fid": 24.8, "accuracy_by_head": {"content": 0.36}, "diversity": 7.5, "recall": 0.4, "foot_skating": 0.07,
                   "acceleration": 9.6}, "real": {"fid": 2.25}}))
    p = study(tmp_path, "--phase", "report", "--json", str(tmp_path / "r.json"), "--plot", str(tmp_path / "r.png"))
    assert p.returncode == 0, p.stderr
    r = json.loads((tmp_path / "r.json").read_text())["cells"]
    base_rows = {row["step"]: row for row in r["lr1e-4 (size study)"]["rows"]}
    assert base_rows[1000]["fid_seed0"] == 24.8 and abs(base_rows[1000]["heldout_total"] - 1 / 1001) < 1e-12
    assert "lr" not in base_rows[1000]  # the probe's own step ran at 1e-12
    final = next(row for row in r["long"]["rows"] if row["step"] == 14000)
    assert final["seeds"] == [0, 1] and abs(final["fid"] - (1e5 / 14000 + 0.5)) < 1e-9 and abs(final["fid_sd"] - 0.5) < 1e-9
    assert final["lr"] == 1e-3 and abs(final["heldout_total"] - 1 / 14000) < 1e-12
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
