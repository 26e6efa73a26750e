#!/usr/bin/python3
"""The paper's experiments on prepared real data, resumable, results appended (issue 7).

    /usr/bin/python3 scripts/experiments.py --scale ci     [--out DIR] [--data DATA.npz]
    /usr/bin/python3 scripts/experiments.py --scale report [--out docs/results]   # hours; rerun to resume

Cells: Table 1 = the six representations x {MDM (x0), vMDM (v)}; Table 3 = vMDM jp with and
without the geometric losses; Table 4 = training time per cell (from the same runs). Figures:
2 = smoothness of each representation over the dataset, 3 = feature heatmaps of one clip per
representation, 7 = pelvis trajectories with and without the Gaussian filter. Every cell gets the
same budget (steps, preset, DDIM steps, sample count, seeds). A cell whose result line exists in
results.jsonl is skipped; an interrupted training resumes from its checkpoint.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "build" / "python"))
VMDM = ROOT / "build" / "bin" / "vmdm"
REPS = ["jp", "rp6jr", "rpqjr", "rpajr", "rpejr", "rpmjr"]
SCALES = {  # train steps, preset, batch, eval samples, DDIM steps, evaluator steps
    "ci": dict(steps=10, preset="tiny", batch=8, num=16, ddim=4, eval_steps=60),
    "report": dict(steps=2000, preset="cpu", batch=64, num=500, ddim=50, eval_steps=1500),
}
METRICS = ["fid", "kid", "precision", "recall", "diversity", "smoothness", "foot_skating", "accuracy"]


def vmdm(*args):
    p = subprocess.run([str(VMDM), *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"vmdm {' '.join(map(str, args))} failed:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return p.stdout


def done_cells(results):
    if not results.exists():
        return {}
    return {r["cell"]: r for r in map(json.loads, results.read_text().splitlines()) if r.get("cell")}


def run_cell(name, rep, objective, geo, cfg, data, evaluator, out, results):
    run_dir = out / "runs" / name
    args = ["--data", data, "--out", run_dir, "--rep", rep, "--objective", objective, "--preset", cfg["preset"],
            "--steps", cfg["steps"], "--batch", cfg["batch"], "--checkpoint-every", max(1, cfg["steps"] // 4), "--resume",
            "--no-progress"] + ([] if geo else ["--no-geo-loss"])
    t0 = time.time()
    vmdm("train", *args)
    train_s = time.time() - t0
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    report = out / "runs" / f"{name}.eval.json"
    vmdm("eval", "--model", run_dir / "checkpoint.pt", "--evaluator", evaluator, "--data", data, "--num", cfg["num"],
         "--steps", cfg["ddim"], "--seed", 0, "--json", report, "--no-progress")
    ev = json.loads(report.read_text())
    row = {"cell": name, "rep": rep, "objective": objective, "geo": geo, "scale": cfg, "train_seconds": train_s,
           "steps_per_s": len(log) / max(log[-1]["elapsed_s"], 1e-9), "final_loss": log[-1]["total"],
           "model": {k: ev["model"][k] for k in METRICS}, "floor": {k: ev["real"][k] for k in METRICS}}
    with open(results, "a") as f:
        f.write(json.dumps(row) + "\n")
    return row


def figures(data, out, jp_model):
    import numpy as np
    import vmdm as vm
    from vmdm import plots

    plt = plots._pyplot()
    z = np.load(data)
    train = z["split"] == 0
    poses, trans = z["poses"][train][:200].astype(np.float64), z["trans"][train][:200].astype(np.float64)
    scores, feats = {}, {}
    for rep in REPS:
        f = vm.encode(rep, poses, trans)
        feats[rep] = f[0]
        scores[rep] = vm.smoothness(f, 1.0)
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.bar(REPS, [scores[r] for r in REPS], color="C0")
    ax.set_ylim(min(scores.values()) - 0.01, 1.0)
    ax.set_ylabel("smoothness (eq. 16, α = 1)")
    ax.set_title("Figure 2: smoothness per representation (200 training windows)")
    fig.tight_layout(), fig.savefig(out / "fig2_smoothness.png", dpi=110), plt.close(fig)
    fig, axes = plt.subplots(1, 6, figsize=(15, 3))
    for ax, rep in zip(axes, REPS):
        f = feats[rep]
        ax.imshow(((f - f.mean(0)) / (f.std(0) + 1e-6)).T, aspect="auto", cmap="coolwarm", vmin=-3, vmax=3)
        ax.set_title(rep), ax.set_xlabel("frame")
    axes[0].set_ylabel("feature (standardised)")
    fig.tight_layout(), fig.savefig(out / "fig3_heatmaps.png", dpi=110), plt.close(fig)
    model = vm.load_model(jp_model)
    fig, axes = plt.subplots(2, 4, figsize=(12, 5), sharex=True)
    for row, smooth in enumerate([1.0, 0.0]):
        for i, m in enumerate(model.sample(num=4, steps=20, seed=3, smooth=smooth)):
            axes[row, i].plot(m.positions[:, 0, 0], label="x"), axes[row, i].plot(m.positions[:, 0, 1], label="y")
            axes[row, i].plot(m.positions[:, 0, 2], label="z")
            axes[row, i].set_title(f"sample {i}, {'σ = 1' if smooth else 'no filter'}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Figure 7: pelvis position (m) over frames, with (top) and without (bottom) the Gaussian filter")
    fig.tight_layout(), fig.savefig(out / "fig7_pelvis.png", dpi=110), plt.close(fig)
    return scores


def write_markdown(rows, scores, cfg, out, scale, data):
    by = {r["cell"]: r for r in rows}
    fmt = lambda v: f"{v:.3g}"  # noqa: E731
    lines = [f"# Results ({scale} scale)", "",
             f"Data: `{data}`. Budget per cell: {cfg['steps']} steps, preset `{cfg['preset']}`, batch {cfg['batch']}; "
             f"evaluation: {cfg['num']} samples, DDIM {cfg['ddim']} steps, seed 0. Command: "
             f"`/usr/bin/python3 scripts/experiments.py --scale {scale}`.", "",
             "## Table 1: representations x objective (model / real-vs-real floor)", "",
             "| rep | objective | " + " | ".join(METRICS) + " |", "|---|---|" + "---|" * len(METRICS)]
    for rep in REPS:
        for obj in ("x0", "v"):
            r = by.get(f"{rep}_{obj}")
            if r:
                lines.append(f"| {rep} | {'MDM (x0)' if obj == 'x0' else 'vMDM (v)'} | "
                             + " | ".join(f"{fmt(r['model'][k])} / {fmt(r['floor'][k])}" for k in METRICS) + " |")
    lines += ["", "## Table 3: vMDM jp with and without the geometric losses", "", "| loss | " + " | ".join(METRICS) + " |",
              "|---|" + "---|" * len(METRICS)]
    for cell, label in (("jp_v_nogeo", "w/o L_g"), ("jp_v", "w/ L_g")):
        if cell in by:
            lines.append(f"| {label} | " + " | ".join(fmt(by[cell]["model"][k]) for k in METRICS) + " |")
    lines += ["", "## Table 4: training time", "", "| cell | steps/s | wall time (s) |", "|---|---|---|"]
    lines += [f"| {r['cell']} | {r['steps_per_s']:.3g} | {r['train_seconds']:.0f} |" for r in rows]
    lines += ["", "## Figures", "", "Figure 2 smoothness: " + ", ".join(f"{k} {v:.4f}" for k, v in scores.items()), "",
              "![fig2](fig2_smoothness.png) ![fig3](fig3_heatmaps.png) ![fig7](fig7_pelvis.png)", ""]
    (out / "results.md").write_text("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", choices=sorted(SCALES), default="ci")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="results folder (default: out/experiments-SCALE)")
    ap.add_argument("--data", type=pathlib.Path, default=None, help="prepared data (default: prepare Bandai-Namco dataset-1)")
    ap.add_argument("--shared", type=pathlib.Path, default=pathlib.Path(os.environ.get("VMDM_SHARED", ROOT.parent / "shared")))
    a = ap.parse_args()
    cfg = SCALES[a.scale]
    out = (a.out or ROOT / "out" / f"experiments-{a.scale}").resolve()
    (out / "runs").mkdir(parents=True, exist_ok=True)
    data = a.data or out / "bandai-namco-1.npz"
    if not pathlib.Path(data).exists():
        vmdm("prepare", "--source", "bandai-namco", "--input", a.shared / "data" / "bandai-namco" / "dataset-1", "--out", data,
             "--no-progress")
    evaluator = out / "evaluator.pt"
    if not evaluator.exists():
        vmdm("train-evaluator", "--data", data, "--out", evaluator, "--steps", cfg["eval_steps"])
    results = out / "results.jsonl"
    cells = [(f"{rep}_{obj}", rep, obj, True) for rep in REPS for obj in ("x0", "v")] + [("jp_v_nogeo", "jp", "v", False)]
    done = done_cells(results)
    for i, (name, rep, obj, geo) in enumerate(cells):
        if name in done:
            print(f"[{i + 1}/{len(cells)}] {name}: done before, skipped", flush=True)
            continue
        row = run_cell(name, rep, obj, geo, cfg, data, evaluator, out, results)
        print(f"[{i + 1}/{len(cells)}] {name}: FID {row['model']['fid']:.3g} (floor {row['floor']['fid']:.3g}), "
              f"{row['steps_per_s']:.2f} steps/s", flush=True)
    rows = list(done_cells(results).values())
    scores = figures(data, out, out / "runs" / "jp_v" / "checkpoint.pt")
    write_markdown(rows, scores, cfg, out, a.scale, data)
    print(f"wrote {out / 'results.md'}")


if __name__ == "__main__":
    main()
