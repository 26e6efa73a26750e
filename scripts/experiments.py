#!/usr/bin/python3
"""The paper's experiments on prepared real data, resumable, results appended (issue 7).

    /usr/bin/python3 scripts/experiments.py --scale ci     [--out DIR] [--data DATA.npz]
    /usr/bin/python3 scripts/experiments.py --scale report [--out docs/results]   # hours; rerun to resume

Cells: Table 1 = the six representations x {MDM (x0), vMDM (v)}; Table 3 = vMDM jp with and
without the geometric losses; Table 4 = training time per cell (from the same runs). Figures:
2 = smoothness of each representation over the dataset, 3 = feature heatmaps of one clip per
representation, 7 = pelvis trajectories with and without the Gaussian filter. Every cell gets the
same budget (steps, preset, DDIM steps, sample count, seeds). A cell whose result line exists in
results.jsonl with the same budget is skipped; an interrupted training resumes from its checkpoint.
--steps overrides the scale's training budget for every cell alike; --jobs 2 trains two cells at
once, each pinned to its own core with one BLAS thread (steps/s in Table 4 are then per core).
"""
import argparse
import concurrent.futures
import json
import os
import pathlib
import subprocess
import sys
import threading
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


def vmdm(*args, core=None):
    """Runs the CLI; with core set, pinned to that CPU with one BLAS and one LibTorch thread."""
    cmd, env = [str(VMDM), *map(str, args)], None
    if core is not None:
        cmd = ["taskset", "-c", str(core)] + cmd
        env = dict(os.environ, VMDM_BLAS_THREADS="1", VMDM_TORCH_THREADS="1")
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise SystemExit(f"vmdm {' '.join(map(str, args))} failed:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return p.stdout


def done_cells(results, cfg):
    """Result rows of this budget only: cells run with another budget are not comparable."""
    if not results.exists():
        return {}
    rows = map(json.loads, results.read_text().splitlines())
    return {r["cell"]: r for r in rows if r.get("cell") and r.get("scale") == cfg}


_results_lock = threading.Lock()


def evaluate_cell(row, seeds, cfg, data, evaluator, out, core=None):
    """Evaluates the cell's model with each sampling seed (an eval report per seed, kept and reused),
    and stores the mean and standard deviation over the seeds in the row."""
    import statistics

    reports, new = [], 0
    for seed in seeds:
        report = out / "runs" / (f"{row['cell']}.eval.json" if seed == 0 else f"{row['cell']}.eval.s{seed}.json")
        if not report.exists():
            new += 1
            vmdm("eval", "--model", out / "runs" / row["cell"] / "checkpoint.pt", "--evaluator", evaluator, "--data", data,
                 "--num", cfg["num"], "--steps", cfg["ddim"], "--seed", seed, "--json", report, "--no-progress", core=core)
        reports.append(json.loads(report.read_text()))
    row["eval_seeds"] = list(seeds)
    row["model"] = {k: statistics.fmean(r["model"][k] for r in reports) for k in METRICS}
    row["model_std"] = {k: statistics.pstdev([r["model"][k] for r in reports]) for k in METRICS}
    row["floor"] = {k: reports[0]["real"][k] for k in METRICS}
    evaluator_info = reports[0]["evaluator"]
    first = evaluator_info["train"]["heads"][0]  # the accuracy column is the first head's (content)
    row["evaluator"] = {"fields": [first["name"]], "test_accuracy": first["test_accuracy"], "chance": first["chance_uniform"]}
    return new


def run_cell(name, rep, objective, geo, cfg, data, evaluator, out, results, seeds, core=None):
    run_dir = out / "runs" / name
    args = ["--data", data, "--out", run_dir, "--rep", rep, "--objective", objective, "--preset", cfg["preset"],
            "--steps", cfg["steps"], "--batch", cfg["batch"], "--checkpoint-every", max(1, cfg["steps"] // 4), "--resume",
            "--no-progress"] + ([] if geo else ["--no-geo-loss"])
    t0 = time.time()
    vmdm("train", *args, core=core)
    train_s = time.time() - t0
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    row = {"cell": name, "rep": rep, "objective": objective, "geo": geo, "scale": cfg, "train_seconds": train_s,
           "steps_per_s": len(log) / max(log[-1]["elapsed_s"], 1e-9), "final_loss": log[-1]["total"],
           "cores": 1 if core is not None else os.cpu_count()}
    evaluate_cell(row, seeds, cfg, data, evaluator, out, core)
    with _results_lock, open(results, "a") as f:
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


# Which value is best in a column: the lowest, the highest, or the nearest the real data's (the floor).
BEST = {"fid": "min", "kid": "min", "precision": "max", "recall": "max", "diversity": "real", "smoothness": "real",
        "foot_skating": "real", "accuracy": "max"}


def _best_cells(rows, metric):
    if not rows:
        return set()
    score = {"min": lambda r: r["model"][metric], "max": lambda r: -r["model"][metric],
             "real": lambda r: abs(r["model"][metric] - r["floor"][metric])}[BEST[metric]]
    best = min(map(score, rows))
    return {r["cell"] for r in rows if score(r) == best}


def _value(row, metric, bold):
    v, sd = row["model"][metric], row.get("model_std", {}).get(metric)
    text = f"{v:.3g}" + (f" ± {sd:.2g}" if sd is not None and len(row.get("eval_seeds", [])) > 1 else "")
    return f"**{text}**" if bold else text


def _metric_table(rows, labels, first_header):
    """Rows of cells (label columns, then the metrics, the best of each in bold) under a floor row."""
    best = {k: _best_cells(rows, k) for k in METRICS}
    n = len(next(iter(labels.values())))
    lines = ["| " + " | ".join(first_header) + " | " + " | ".join(METRICS) + " |", "|" + "---|" * (n + len(METRICS))]
    if rows:
        floor = rows[0]["floor"]
        lines.append("| " + " | ".join(["real-vs-real floor"] + [""] * (n - 1)) + " | "
                     + " | ".join(f"{floor[k]:.3g}" for k in METRICS) + " |")
    for r in rows:
        lines.append("| " + " | ".join(labels[r["cell"]]) + " | "
                     + " | ".join(_value(r, k, r["cell"] in best[k]) for k in METRICS) + " |")
    return lines


def write_markdown(rows, scores, cfg, out, scale, data, md_path):
    """The tables and figures as markdown at md_path; a discussion.md beside the results is appended."""
    by = {r["cell"]: r for r in rows}
    img = os.path.relpath(out, md_path.parent)
    img = "" if img == "." else img + "/"
    seeds = max((len(r.get("eval_seeds", [0])) for r in rows), default=1)
    def rel(path):
        return os.path.relpath(path, ROOT) if pathlib.Path(path).resolve().is_relative_to(ROOT) else str(path)

    command = (f"/usr/bin/python3 scripts/experiments.py --scale {scale}"
               + (f" --steps {cfg['steps']}" if cfg["steps"] != SCALES[scale]["steps"] else "")
               + (" --jobs 2" if rows and rows[0].get("cores") == 1 else "")
               + f" --out {rel(out)} --data {pathlib.Path(data).name}" + f" --markdown {rel(md_path)}")
    floors = {json.dumps(r["floor"], sort_keys=True) for r in rows}
    ev = rows[0]["evaluator"]
    lines = [f"# Results ({scale} scale)", "",
             f"Data: `{pathlib.Path(data).name}` (by default Bandai-Namco dataset-1, `vmdm prepare --source bandai-namco`). "
             f"Budget per cell: {cfg['steps']} training steps, preset `{cfg['preset']}`, batch {cfg['batch']}. "
             f"Evaluation: {cfg['num']} generated motions per seed, DDIM {cfg['ddim']} steps, no guidance, "
             + (f"mean ± standard deviation over sampling seeds 0–{seeds - 1}" if seeds > 1 else "sampling seed 0")
             + f". Evaluator ({', '.join(ev['fields'])}) test accuracy {ev['test_accuracy']:.3f}, chance "
             f"{ev['chance']:.3g}. Command: `{command}`. "
             "The first row of each table is the real-vs-real floor: the training split against the test split "
             "under the same evaluator (for diversity, smoothness and foot skating it is the real data's value). "
             "Bold: the best cell of a column (lowest FID, KID; highest precision, recall, accuracy; nearest the "
             "real data for diversity, smoothness, foot skating). Tables and figures are written by the script; "
             "the discussion at the end by hand.", ""]
    if len(floors) > 1:
        lines += ["**Warning:** the cells do not share one floor (different data or evaluator).", ""]
    t1 = [by[f"{rep}_{obj}"] for rep in REPS for obj in ("x0", "v") if f"{rep}_{obj}" in by]
    labels = {r["cell"]: [r["rep"], "MDM (x0)" if r["objective"] == "x0" else "vMDM (v)"] for r in t1}
    lines += ["## Table 1: representations × objective", ""] + _metric_table(t1, labels, ["rep", "objective"])
    t3 = [by[c] for c in ("jp_v_nogeo", "jp_v") if c in by]
    labels = {"jp_v_nogeo": ["vMDM jp, w/o L_g"], "jp_v": ["vMDM jp, w/ L_g"]}
    lines += ["", "## Table 3: vMDM (jp) with and without the geometric losses", ""]
    lines += _metric_table(t3, labels, ["loss"])
    lines += ["", "## Table 4: training time", "",
              f"Measured during the runs above ({rows[0].get('cores', '?')} core(s) per training). Time per step vs "
              "jp: this cell's seconds per step over those of the jp cell with the same objective.", "",
              "| cell | steps/s | time per step vs jp | wall time (s) | final loss |", "|---|---|---|---|---|"]
    for r in rows:
        jp = by.get(f"jp_{r['objective']}")
        rel = f"{jp['steps_per_s'] / r['steps_per_s']:.2f}×" if jp else ""
        lines.append(f"| {r['cell']} | {r['steps_per_s']:.3g} | {rel} | {r['train_seconds']:.0f} | {r['final_loss']:.3g} |")
    lines += ["", "## Figures", "",
              "Figure 2: smoothness (eq. 16, α = 1, on each representation's raw features: metres, radians, unit quaternions) of 200 training "
              "windows: " + ", ".join(f"{k} {v:.4f}" for k, v in scores.items()) + ".", "",
              f"![Figure 2]({img}fig2_smoothness.png)", "",
              "Figure 3: the features of one training window per representation (standardised per feature).", "",
              f"![Figure 3]({img}fig3_heatmaps.png)", "",
              "Figure 7: pelvis trajectories of four vMDM jp samples with and without the Gaussian filter.", "",
              f"![Figure 7]({img}fig7_pelvis.png)", ""]
    discussion = out / "discussion.md"
    if discussion.exists():
        lines += [discussion.read_text()]
    md_path.write_text("\n".join(lines))


def on_cores(fn, items, jobs):
    """fn(item, core) for every item, `jobs` at a time; with jobs > 1 each call gets a core of its own
    (core None: the whole machine)."""
    free, lock = list(range(jobs)) if jobs > 1 else [None], threading.Lock()

    def call(item):
        with lock:
            core = free.pop()
        try:
            fn(item, core)
        finally:
            with lock:
                free.append(core)

    with concurrent.futures.ThreadPoolExecutor(jobs) as pool:
        for f in [pool.submit(call, item) for item in items]:
            f.result()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", choices=sorted(SCALES), default="ci")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="results folder (default: out/experiments-SCALE)")
    ap.add_argument("--data", type=pathlib.Path, default=None, help="prepared data (default: prepare Bandai-Namco dataset-1)")
    ap.add_argument("--steps", type=int, default=None, help="training steps per cell (default: the scale's)")
    ap.add_argument("--markdown", type=pathlib.Path, default=None, help="where results.md goes (default: in --out)")
    ap.add_argument("--eval-seeds", type=int, default=None, help="sampling seeds per evaluation, mean ± std reported "
                    "(default: 1 at ci scale, 3 at report)")
    ap.add_argument("--jobs", type=int, default=1, choices=[1, 2], help="cells trained at once (2: one core each)")
    ap.add_argument("--shared", type=pathlib.Path, default=pathlib.Path(os.environ.get("VMDM_SHARED", ROOT.parent / "shared")))
    a = ap.parse_args()
    cfg = dict(SCALES[a.scale])
    if a.steps:
        cfg["steps"] = a.steps
    out = (a.out or ROOT / "out" / f"experiments-{a.scale}").resolve()
    (out / "runs").mkdir(parents=True, exist_ok=True)
    data = a.data or out / "bandai-namco-1.npz"
    if not pathlib.Path(data).exists():
        vmdm("prepare", "--source", "bandai-namco", "--input", a.shared / "data" / "bandai-namco" / "dataset-1", "--out", data,
             "--no-progress")
    evaluator = out / "evaluator.pt"
    if not evaluator.exists():
        vmdm("train-evaluator", "--data", data, "--out", evaluator, "--steps", cfg["eval_steps"], "--heads", "content")
    results = out / "results.jsonl"
    seeds = list(range(a.eval_seeds or (3 if a.scale == "report" else 1)))
    cells = [(f"{rep}_{obj}", rep, obj, True) for rep in REPS for obj in ("x0", "v")] + [("jp_v_nogeo", "jp", "v", False)]
    done = done_cells(results, cfg)
    todo = [c for c in cells if c[0] not in done]
    for name in sorted(set(done) & {c[0] for c in cells}):
        print(f"{name}: done before, skipped", flush=True)
    def train_and_evaluate(cell, core):
        row = run_cell(*cell, cfg, data, evaluator, out, results, seeds, core=core)
        print(f"{cell[0]}: FID {row['model']['fid']:.3g} (floor {row['floor']['fid']:.3g}), "
              f"{row['steps_per_s']:.2f} steps/s, {row['train_seconds']:.0f} s", flush=True)

    on_cores(train_and_evaluate, todo, a.jobs)
    rows = [json.loads(line) for line in results.read_text().splitlines()]

    def summarise(row, core):  # the row's numbers from its eval reports; seeds missing there are run now
        if evaluate_cell(row, seeds, cfg, data, evaluator, out, core):
            print(f"{row['cell']}: evaluated with seeds {seeds}", flush=True)

    on_cores(summarise, [r for r in rows if r.get("scale") == cfg], a.jobs)
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    order = [c[0] for c in cells]
    rows = sorted(done_cells(results, cfg).values(), key=lambda r: order.index(r["cell"]) if r["cell"] in order else 99)
    scores = figures(data, out, out / "runs" / "jp_v" / "checkpoint.pt")
    md_path = (a.markdown or out / "results.md").resolve()
    md_path.parent.mkdir(parents=True, exist_ok=True)
    write_markdown(rows, scores, cfg, out, a.scale, data, md_path)
    print(f"wrote {md_path}")


if __name__ == "__main__":
    main()
