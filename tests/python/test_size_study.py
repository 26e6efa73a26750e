"""scripts/size_study.py: the wall-clock budget, the resume and the report, driven through a stand-in
CLI (the real trainings take 40 minutes a size; the script only orchestrates them)."""
import json
import os
import subprocess
import textwrap

from conftest import ROOT

# Stands in for `vmdm`: a training segment takes 0.4 s and writes the step into its checkpoint; an
# evaluation's FID falls with the step and depends on the seed; info prints a parameter count.
FAKE_CLI = textwrap.dedent('''\
    #!/usr/bin/python3
    import json, pathlib, sys, time
    argv = sys.argv[1:]
    opt = lambda name: argv[argv.index(name) + 1]
    if argv[0] == "train":
        out = pathlib.Path(opt("--out"))
        if ("--resume" in argv) != out.exists():
            sys.exit("resume flag wrong")
        out.mkdir(exist_ok=True)
        time.sleep(0.4)
        (out / "checkpoint.pt").write_text(opt("--steps"))
        with open(out.parent / "calls.txt", "a") as f:
            f.write(" ".join(argv) + "\\n")
    elif argv[0] == "eval":
        step = int(pathlib.Path(opt("--model")).read_text())
        seed = int(opt("--seed"))
        side = {"fid": 100.0 / step + seed, "accuracy_by_head": {"content": 0.5, "style": 0.6}, "diversity": 8.0,
                "recall": 0.5, "foot_skating": 0.07, "acceleration": 4.0}
        pathlib.Path(opt("--json")).write_text(json.dumps({"model": side, "real": {"fid": 2.25},
                                                            "timings": {"seconds_per_motion": 0.1}}))
    elif argv[0] == "info":
        print(argv[1] + ": vMDM checkpoint, format version 2, rpmjr/x0, 10 steps, 1234 parameters")
''')


def run_study(tmp_path, *args):
    cli = tmp_path / "vmdm"
    cli.write_text(FAKE_CLI)
    cli.chmod(0o755)
    env = dict(os.environ, VMDM_CLI=str(cli))
    cmd = ["/usr/bin/python3", str(ROOT / "scripts" / "size_study.py"), "--data", "d.npz", "--evaluator", "e.pt",
           "--out", str(tmp_path / "study"), "--sizes", "cpu", "--budget-min", str(2.0 / 60), *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return p


def test_budget_resume_and_report(tmp_path):
    run_study(tmp_path, "--phase", "train")
    study = tmp_path / "study"
    rows = [json.loads(x) for x in (study / "progress_cpu.jsonl").read_text().splitlines() if x.startswith("{")]
    budget = 2.0 * 1.03
    # It stops at the first segment whose successor would pass the budget, and not before.
    assert rows[-1]["wall_s"] + rows[-1]["segment_s"] > budget
    assert all(r["wall_s"] + r["segment_s"] <= budget for r in rows[:-1])
    assert [r["step"] for r in rows] == [1000 * (i + 1) for i in range(len(rows))] and len(rows) >= 2
    calls = (study / "calls.txt").read_text().splitlines()
    assert len(calls) == len(rows) and "--resume" not in calls[0] and all("--resume" in c for c in calls[1:])
    assert all("--preset cpu" in c and "--precision bf16" in c and "--contact-channels" in c for c in calls)
    assert sorted(p.name for p in (study / "ck_cpu").iterdir()) == sorted(f"step_{r['step']}.pt" for r in rows)

    # A second run trains nothing more; then it scores every checkpoint and the last with 3 seeds.
    out = tmp_path / "size.json"
    run_study(tmp_path, "--json", str(out), "--plot", str(tmp_path / "size.png"))
    assert len((study / "calls.txt").read_text().splitlines()) == len(rows)
    result = json.loads(out.read_text())["sizes"]["cpu"]
    assert [c["step"] for c in result["curve"]] == [r["step"] for r in rows]
    assert [c["fid"] for c in result["curve"]] == [100.0 / r["step"] for r in rows]
    last = rows[-1]["step"]
    assert result["final"]["seeds"] == 3 and abs(result["final"]["fid"] - (100.0 / last + 1)) < 1e-9
    assert abs(result["final"]["fid_sd"] - 1.0) < 1e-9  # seeds 0, 1, 2 add 0, 1, 2
    assert result["parameters"] == 1234 and result["steps"] == last
    assert abs(result["steps_per_s"] - last / rows[-1]["wall_s"]) < 1e-9
    assert (tmp_path / "size.png").stat().st_size > 10_000
