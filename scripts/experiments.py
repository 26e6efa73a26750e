#!/usr/bin/python3
"""The paper's experiments on prepared real data, resumable per cell, results appended (issues 7, 11).

    /usr/bin/python3 scripts/experiments.py --scale ci     [--out DIR] [--data DATA.npz]
    /usr/bin/python3 scripts/experiments.py --scale merged --data all.npz --evaluator EVAL.pt \\
        --out docs/results/merged --runs .cache/experiments --markdown docs/results.md   # hours; rerun to resume

Cells: Table 1 = the six representations x {MDM (x0), vMDM (v)}; Table 3 = vMDM jp with and
without the geometric losses; Table 4 = training time per cell (from the same runs). At the ci and
merged scales three focused experiments on vMDM jp follow (issue 11): (a) the loss weighting
(paper: omega = alpha_bar, min-SNR-5, none), each model sampled with DDIM 50, DDIM 200 and DDPM 1000;
(b) the geometric-loss weight lambda in {0, 0.1, 1}; (c) v vs x0 under the best weighting of (a);
and a second training seed for the three best Table 1 cells. Figures: 2 = smoothness of each
representation over the dataset, 3 = feature heatmaps of one clip per representation, 7 = pelvis
trajectories with and without the Gaussian filter. Every cell gets the same budget (steps, preset,
precision, DDIM steps, sample count, seeds). A cell whose result line exists in results.jsonl with
the same budget is skipped; an interrupted training resumes from its checkpoint. --steps overrides
the scale's training budget for every cell alike; --jobs 2 trains two cells at once, each pinned to
its own core with one BLAS thread (steps/s in Table 4 are then per core).
"""
import argparse
import concurrent.futures
import json
import os
import pathlib
import statistics
import subprocess
import sys
import threading

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "build" / "python"))
VMDM = pathlib.Path(os.environ.get("VMDM_CLI", ROOT / "build" / "bin" / "vmdm"))  # a snapshot keeps a long study safe from rebuilds
REPS = ["jp", "rp6jr", "rpqjr", "rpajr", "rpejr", "rpmjr"]
# train steps, preset, batch, eval samples, DDIM steps, evaluator steps [, training precision, evaluator
# heads, the sampler sweep of experiment (a) as (sampler, steps)]. "report" is the dataset-1 study of
# issue 7 (docs/results/results.jsonl); "merged" the study of issue 11 on all the prepared data.
SCALES = {
    "ci": dict(steps=10, preset="tiny", batch=8, num=16, ddim=4, eval_steps=60,
               samplers=[["ddim", 8], ["ddpm", 1000]]),
    "report": dict(steps=2000, preset="cpu", batch=64, num=500, ddim=50, eval_steps=1500),
    "merged": dict(steps=1800, preset="cpu", batch=64, num=500, ddim=50, eval_steps=3000, precision="bf16",
                   heads="content,style", samplers=[["ddim", 200], ["ddpm", 1000]]),
}
# Every metric a row may carry, in table order; a table shows those all its rows have.
ALL_METRICS = ["fid", "kid", "precision", "recall", "diversity", "smoothness", "foot_skating", "skate_ratio",
               "accuracy", "accuracy_content", "accuracy_style"]
FOCUSED = ("ci", "merged")  # scales with the focused experiments and the second training seeds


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


def cell(name, rep, objective, geo=True, weighting="paper", lam=1.0, seed=0):
    """One training configuration; the defaults are Table 1's."""
    return {"cell": name, "rep": rep, "objective": objective, "geo": geo, "weighting": weighting, "lambda": lam,
            "train_seed": seed}


def table1_cells():
    return [cell(f"{rep}_{obj}", rep, obj) for rep in REPS for obj in ("x0", "v")] + [
        cell("jp_v_nogeo", "jp", "v", geo=False)]


WEIGHTINGS = ["paper", "min-snr", "none"]  # experiment (a); the paper's is Table 1's jp_v


def weighting_cell(objective, weighting):
    """The cell of vMDM/MDM jp under a weighting; for x0 the paper's weighting is none (MDM's plain MSE)."""
    if weighting == "paper" or (objective == "x0" and weighting == "none"):
        return f"jp_{objective}"
    return cell(f"jp_{objective}_{weighting.replace('-', '')}", "jp", objective, weighting=weighting)["cell"]


def focused_cells():
    """Experiments (a) and (b): they need nothing but Table 1's jp_v."""
    return [cell(weighting_cell("v", w), "jp", "v", weighting=w) for w in WEIGHTINGS[1:]] + [
        cell("jp_v_lambda0.1", "jp", "v", lam=0.1)]


def best_weighting(by):
    """Experiment (a)'s winner: the weighting whose jp_v model has the lowest FID under DDIM (the default)."""
    rows = [(by[weighting_cell("v", w)]["model"]["fid"], w) for w in WEIGHTINGS if weighting_cell("v", w) in by]
    return min(rows)[1] if len(rows) == len(WEIGHTINGS) else None


def dependent_cells(by):
    """Cells that depend on results: (c) x0 under (a)'s best weighting, and a second training seed for
    the three best Table 1 cells by FID (once Table 1 is complete)."""
    cells = []
    w = best_weighting(by)
    if w is not None and weighting_cell("x0", w) != "jp_x0":
        cells.append(cell(weighting_cell("x0", w), "jp", "x0", weighting=w))
    t1 = [c["cell"] for c in table1_cells()[:12]]
    if all(c in by for c in t1):
        for name in sorted(t1, key=lambda c: by[c]["model"]["fid"])[:3]:
            r = by[name]
            cells.append(cell(f"{name}_seed1", r["rep"], r["objective"], seed=1))
    return cells


def done_cells(results, cfg):
    """Result rows of this budget only: cells run with another budget are not comparable."""
    if not results.exists():
        return {}
    rows = map(json.loads, results.read_text().splitlines())
    return {r["cell"]: r for r in rows if r.get("cell") and r.get("scale") == cfg}


_results_lock = threading.Lock()


def _report_path(runs, name, seed, sampler=None):
    tag = "" if sampler is None else f".{sampler[0]}{sampler[1]}"
    return runs / (f"{name}.eval{tag}.json" if seed == 0 else f"{name}.eval{tag}.s{seed}.json")


def _flat_metrics(part):
    """The report's metrics, per-head accuracies as accuracy_<head>."""
    m = {k: part[k] for k in ALL_METRICS if k in part and part[k] is not None}
    heads = part.get("accuracy_by_head") or {}
    if len(heads) > 1:  # one column per head; "accuracy" would repeat the first head's
        m.pop("accuracy", None)
        m.update({f"accuracy_{head}": acc for head, acc in heads.items()})
    return m


def _eval(row, seed, sampler, cfg, data, evaluator, runs, core):
    report = _report_path(runs, row["cell"], seed, sampler)
    if report.exists():
        return json.loads(report.read_text()), 0
    kind, steps = sampler or ("ddim", cfg["ddim"])
    vmdm("eval", "--model", runs / row["cell"] / "checkpoint.pt", "--evaluator", evaluator, "--data", data,
         "--num", cfg["num"], "--sampler", kind, "--steps", steps, "--seed", seed, "--json", report,
         "--precision", cfg.get("precision", "fp32"), "--no-progress", core=core)
    return json.loads(report.read_text()), 1


def evaluate_cell(row, seeds, cfg, data, evaluator, runs, core=None, sweep=False):
    """Evaluates the cell's model with each sampling seed (an eval report per seed, kept and reused),
    and stores the mean and standard deviation over the seeds in the row. With sweep, also the
    scale's other samplers (experiment (a)), sampling seed 0 only."""
    reports, new = [], 0
    for seed in seeds:
        report, n = _eval(row, seed, None, cfg, data, evaluator, runs, core)
        reports.append(report)
        new += n
    metrics = [_flat_metrics(r["model"]) for r in reports]
    row["eval_seeds"] = list(seeds)
    row["model"] = {k: statistics.fmean(m[k] for m in metrics) for k in metrics[0]}
    row["model_std"] = {k: statistics.pstdev([m[k] for m in metrics]) for k in metrics[0]}
    row["floor"] = _flat_metrics(reports[0]["real"])
    heads = reports[0]["evaluator"]["train"]["heads"]
    row["evaluator"] = {"fields": [h["name"] for h in heads], "test_accuracy": heads[0]["test_accuracy"],
                        "chance": heads[0]["chance_uniform"]}
    if sweep:
        row["samplers"] = {}
        for sampler in cfg.get("samplers", []):
            report, n = _eval(row, 0, sampler, cfg, data, evaluator, runs, core)
            row["samplers"][f"{sampler[0]}{sampler[1]}"] = _flat_metrics(report["model"])
            new += n
    return new


def run_cell(c, cfg, data, evaluator, runs, results, seeds, core=None, sweep=False):
    run_dir = runs / c["cell"]
    args = ["--data", data, "--out", run_dir, "--rep", c["rep"], "--objective", c["objective"], "--preset", cfg["preset"],
            "--steps", cfg["steps"], "--batch", cfg["batch"], "--checkpoint-every", max(1, cfg["steps"] // 4), "--resume",
            "--no-progress", "--no-plot"]
    args += [] if c["geo"] else ["--no-geo-loss"]
    args += [] if c["weighting"] == "paper" else ["--weighting", c["weighting"]]
    if c["lambda"] != 1.0:
        args += [a for k in ("pos", "vel", "foot") for a in (f"--lambda-{k}", c["lambda"])]
    args += [] if c["train_seed"] == 0 else ["--seed", c["train_seed"]]
    args += ["--precision", cfg["precision"]] if "precision" in cfg else []
    vmdm("train", *args, core=core)
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    # the log's clock, not this call's: a resumed training spans several calls
    row = dict(c, scale=cfg, train_seconds=log[-1]["elapsed_s"], steps_per_s=len(log) / max(log[-1]["elapsed_s"], 1e-9),
               final_loss=log[-1]["total"], cores=1 if core is not None else len(os.sched_getaffinity(0)))
    evaluate_cell(row, seeds, cfg, data, evaluator, runs, core, sweep=sweep)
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
    if jp_model is None:
        return scores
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
        "foot_skating": "real", "skate_ratio": "real", "accuracy": "max", "accuracy_content": "max",
        "accuracy_style": "max"}


def metrics_of(rows):
    return [k for k in ALL_METRICS if rows and all(k in r["model"] and k in r["floor"] for r in rows)]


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
    metrics = metrics_of(rows)
    best = {k: _best_cells(rows, k) for k in metrics}
    n = len(first_header)
    lines = ["| " + " | ".join(first_header) + " | " + " | ".join(metrics) + " |", "|" + "---|" * (n + len(metrics))]
    if rows:
        floor = rows[0]["floor"]
        lines.append("| " + " | ".join(["real-vs-real floor"] + [""] * (n - 1)) + " | "
                     + " | ".join(f"{floor[k]:.3g}" for k in metrics) + " |")
    for r in rows:
        lines.append("| " + " | ".join(labels[r["cell"]]) + " | "
                     + " | ".join(_value(r, k, r["cell"] in best[k]) for k in metrics) + " |")
    return lines


def _objective(r):
    return "MDM (x0)" if r["objective"] == "x0" else "vMDM (v)"


def _focused_tables(by, cfg):
    """Experiments (a), (b), (c) and the training seeds, for the rows that exist so far."""
    lines = []
    sweep = [("ddim", cfg["ddim"])] + [tuple(s) for s in cfg.get("samplers", [])]
    a_rows = [(w, by[weighting_cell("v", w)]) for w in WEIGHTINGS if weighting_cell("v", w) in by]
    if a_rows:
        cols = ["fid", "smoothness", "foot_skating"]
        floor = a_rows[0][1]["floor"]
        lines += ["", "## Experiment (a): does the loss weighting make v models jitter?", "",
                  "vMDM jp, trained alike but for the weight ω(t) of the v loss (paper: ω = ᾱ_t; min-SNR-5; none), each "
                  f"sampled with every sampler (DDIM {cfg['ddim']} with the table's seeds; the others with sampling seed 0). "
                  f"Real data: FID floor {floor['fid']:.3g}, smoothness {floor['smoothness']:.3g}, foot skating "
                  f"{floor['foot_skating']:.3g} m/s.", "",
                  "| weighting | " + " | ".join(f"{c} {k.upper()} {n}" for k, n in sweep for c in cols) + " |",
                  "|---|" + "---|" * (len(cols) * len(sweep))]
        for w, r in a_rows:
            cells = []
            for k, n in sweep:
                m = r["model"] if (k, n) == sweep[0] else r.get("samplers", {}).get(f"{k}{n}")
                cells += [f"{m[c]:.3g}" if m else "" for c in cols]
            lines.append(f"| {w} | " + " | ".join(cells) + " |")
    b_cells = [c for c in ("jp_v_nogeo", "jp_v_lambda0.1", "jp_v") if c in by]
    if b_cells:
        labels = {"jp_v_nogeo": ["0 (w/o L_g)"], "jp_v_lambda0.1": ["0.1"], "jp_v": ["1 (paper)"]}
        lines += ["", "## Experiment (b) and Table 3: vMDM jp with the geometric losses weighted by λ", "",
                  "λ multiplies each of the position, velocity and foot-contact losses.", ""]
        lines += _metric_table([by[c] for c in b_cells], labels, ["λ"])
    w = best_weighting(by)
    c_cells = [] if w is None else [c for c in (weighting_cell("v", w), weighting_cell("x0", w)) if c in by]
    if c_cells:
        lines += ["", f"## Experiment (c): v vs x0 under the best weighting of (a) ({w})", ""]
        lines += _metric_table([by[c] for c in c_cells], {c: [_objective(by[c])] for c in c_cells}, ["objective"])
    seed_cells = sorted(c for c in by if c.endswith("_seed1") and c[:-len("_seed1")] in by)
    if seed_cells:
        rows, labels = [], {}
        for c in seed_cells:
            base = c[:-len("_seed1")]
            for name, s in ((base, 0), (c, 1)):
                rows.append(by[name])
                labels[name] = [by[base]["rep"], _objective(by[base]), str(s)]
        lines += ["", "## Training seeds: the three best Table 1 cells trained twice", "",
                  "A gap between two cells is larger than noise where it exceeds the spread between their two seeds.", ""]
        lines += _metric_table(rows, labels, ["rep", "objective", "training seed"])
    return lines


def write_markdown(rows, scores, cfg, out, scale, data, md_path, command, planned):
    """The tables and figures as markdown at md_path; a discussion.md beside the results is appended."""
    by = {r["cell"]: r for r in rows}
    img = os.path.relpath(out, md_path.parent)
    img = "" if img == "." else img + "/"
    seeds = max((len(r.get("eval_seeds", [0])) for r in rows), default=1)
    floors = {json.dumps(r["floor"], sort_keys=True) for r in rows}
    ev = rows[0]["evaluator"]
    progress = [] if len(rows) >= planned else [
        f"**In progress:** {len(rows)} of {planned} cells so far (the script resumes where it stopped).", ""]
    lines = [f"# Results ({scale} scale)", ""] + progress + [
             f"Data: `{pathlib.Path(data).name}`. "
             f"Budget per cell: {cfg['steps']} training steps, preset `{cfg['preset']}`, batch {cfg['batch']}"
             + (f", {cfg['precision']} products" if "precision" in cfg else "") + ". "
             f"Evaluation: {cfg['num']} generated motions per seed, DDIM {cfg['ddim']} steps, no guidance, "
             + (f"mean ± standard deviation over sampling seeds 0–{seeds - 1}" if seeds > 1 else "sampling seed 0")
             + f". Evaluator (heads {', '.join(ev['fields'])}) test accuracy of the first head {ev['test_accuracy']:.3f}, "
             f"chance {ev['chance']:.3g}. Command: `{command}`. "
             "The first row of each table is the real-vs-real floor: the training split against the test split "
             "under the same evaluator (for diversity, smoothness and foot skating it is the real data's value). "
             "Bold: the best cell of a column (lowest FID, KID; highest precision, recall, accuracy; nearest the "
             "real data for diversity, smoothness, foot skating). Tables and figures are written by the script; "
             "the discussion at the end by hand.", ""]
    if len(floors) > 1:
        lines += ["**Warning:** the cells do not share one floor (different data or evaluator).", ""]
    t1 = [by[f"{rep}_{obj}"] for rep in REPS for obj in ("x0", "v") if f"{rep}_{obj}" in by]
    labels = {r["cell"]: [r["rep"], _objective(r)] for r in t1}
    lines += ["## Table 1: representations × objective", ""] + _metric_table(t1, labels, ["rep", "objective"])
    if scale in FOCUSED:
        lines += _focused_tables(by, cfg)
    else:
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
        ratio = f"{jp['steps_per_s'] / r['steps_per_s']:.2f}×" if jp else ""
        lines.append(f"| {r['cell']} | {r['steps_per_s']:.3g} | {ratio} | {r['train_seconds']:.0f} | {r['final_loss']:.3g} |")
    lines += ["", "## Figures", ""]
    if scores:
        lines += ["Figure 2: smoothness (eq. 16, α = 1, on each representation's raw features: metres, radians, unit "
                  "quaternions) of 200 training windows: " + ", ".join(f"{k} {v:.4f}" for k, v in scores.items()) + ".", "",
                  f"![Figure 2]({img}fig2_smoothness.png)", "",
                  "Figure 3: the features of one training window per representation (standardised per feature).", "",
                  f"![Figure 3]({img}fig3_heatmaps.png)", ""]
    if (out / "fig7_pelvis.png").exists():
        lines += ["Figure 7: pelvis trajectories of four vMDM jp samples with and without the Gaussian filter.", "",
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
    ap.add_argument("--out", type=pathlib.Path, default=None, help="results folder: results.jsonl, figures, eval reports "
                    "(default: out/experiments-SCALE)")
    ap.add_argument("--runs", type=pathlib.Path, default=None, help="training runs and eval reports (default: OUT/runs; "
                    "point it at an ignored cache folder for long studies)")
    ap.add_argument("--data", type=pathlib.Path, default=None, help="prepared data (default: prepare Bandai-Namco dataset-1)")
    ap.add_argument("--evaluator", type=pathlib.Path, default=None, help="evaluator to use (default: OUT/evaluator.pt, "
                    "trained on --data when missing)")
    ap.add_argument("--steps", type=int, default=None, help="training steps per cell (default: the scale's)")
    ap.add_argument("--markdown", type=pathlib.Path, default=None, help="where results.md goes (default: in --out)")
    ap.add_argument("--eval-seeds", type=int, default=None, help="sampling seeds per evaluation, mean ± std reported "
                    "(default: 1 at ci scale, 3 otherwise)")
    ap.add_argument("--jobs", type=int, default=1, choices=[1, 2], help="cells trained at once (2: one core each)")
    ap.add_argument("--only-table1", action="store_true", help="train Table 1's cells first, nothing else")
    ap.add_argument("--tables-only", action="store_true", help="write the markdown from the rows so far; train and "
                    "evaluate nothing (a study in progress)")
    ap.add_argument("--shared", type=pathlib.Path, default=pathlib.Path(os.environ.get("VMDM_SHARED", ROOT.parent / "shared")))
    a = ap.parse_args()
    cfg = dict(SCALES[a.scale])
    if a.steps:
        cfg["steps"] = a.steps
    out = (a.out or ROOT / "out" / f"experiments-{a.scale}").resolve()
    runs = (a.runs or out / "runs").resolve()
    runs.mkdir(parents=True, exist_ok=True)
    data = a.data or out / "bandai-namco-1.npz"
    if not pathlib.Path(data).exists():
        vmdm("prepare", "--source", "bandai-namco", "--input", a.shared / "data" / "bandai-namco" / "dataset-1", "--out", data,
             "--no-progress")
    evaluator = a.evaluator or out / "evaluator.pt"
    if not evaluator.exists():
        if a.tables_only:
            raise SystemExit(f"--tables-only: no evaluator at {evaluator} (give --evaluator)")
        vmdm("train-evaluator", "--data", data, "--out", evaluator, "--steps", cfg["eval_steps"],
             "--heads", cfg.get("heads", "content"))
    results = out / "results.jsonl"
    seeds = list(range(a.eval_seeds or (1 if a.scale == "ci" else 3)))
    focused = a.scale in FOCUSED
    sweep_cells = {weighting_cell("v", w) for w in WEIGHTINGS} if focused else set()
    done = done_cells(results, cfg)

    def train_and_evaluate(c, core):
        row = run_cell(c, cfg, data, evaluator, runs, results, seeds, core=core, sweep=c["cell"] in sweep_cells)
        done[row["cell"]] = row
        print(f"{c['cell']}: FID {row['model']['fid']:.3g} (floor {row['floor']['fid']:.3g}), "
              f"{row['steps_per_s']:.2f} steps/s, {row['train_seconds']:.0f} s", flush=True)

    # Stages: Table 1 (and jp_v_nogeo), then (a)'s weightings, then (b) together with the cells that
    # depend on Table 1 and (a) ((c), the second seeds), so both cores stay busy.
    weightings = [c for c in focused_cells() if c["cell"] in {weighting_cell("v", w) for w in WEIGHTINGS}]
    stages = [table1_cells] + ([] if a.only_table1 or not focused else [
        lambda: weightings, lambda: [c for c in focused_cells() if c not in weightings] + dependent_cells(done)])
    planned = len(table1_cells()) + (len(focused_cells()) + 3 if focused else 0)
    for stage in [] if a.tables_only else stages:
        cells = stage()
        for c in cells:
            if c["cell"] in done:
                print(f"{c['cell']}: done before, skipped", flush=True)
        on_cores(train_and_evaluate, [c for c in cells if c["cell"] not in done], a.jobs)
    rows = [json.loads(line) for line in results.read_text().splitlines()]

    def complete(row):  # rows carry their numbers: a new machine without the runs folder rewrites the tables
        sweep = row["cell"] in sweep_cells
        return row.get("eval_seeds") == seeds and (not sweep or len(row.get("samplers", {})) == len(cfg["samplers"]))

    def summarise(row, core):  # the row's numbers from its eval reports; seeds or samplers missing there are run now
        if complete(row):
            return
        if evaluate_cell(row, seeds, cfg, data, evaluator, runs, core, sweep=row["cell"] in sweep_cells):
            print(f"{row['cell']}: evaluated with seeds {seeds}", flush=True)

    on_cores(summarise, [] if a.tables_only else [r for r in rows if r.get("scale") == cfg], a.jobs)
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    order = [c["cell"] for c in table1_cells() + (focused_cells() if focused else [])]
    rows = sorted(done_cells(results, cfg).values(), key=lambda r: order.index(r["cell"]) if r["cell"] in order else 99)
    planned += sum(1 for c in dependent_cells(done_cells(results, cfg)) if not c["cell"].endswith("_seed1"))
    jp_model = runs / "jp_v" / "checkpoint.pt"
    scores = figures(data, out, jp_model if jp_model.exists() else None)
    md_path = (a.markdown or out / "results.md").resolve()
    md_path.parent.mkdir(parents=True, exist_ok=True)

    def rel(path):
        return os.path.relpath(path, ROOT) if pathlib.Path(path).resolve().is_relative_to(ROOT) else str(path)

    command = (f"/usr/bin/python3 scripts/experiments.py --scale {a.scale}"
               + (f" --steps {cfg['steps']}" if cfg["steps"] != SCALES[a.scale]["steps"] else "")
               + (f" --jobs {a.jobs}" if a.jobs > 1 else "")
               + f" --data {pathlib.Path(data).name}" + (f" --evaluator {evaluator.name}" if a.evaluator else "")
               + f" --out {rel(out)}" + (f" --runs {rel(runs)}" if a.runs else "") + f" --markdown {rel(md_path)}")
    write_markdown(rows, scores, cfg, out, a.scale, data, md_path, command, planned)
    print(f"wrote {md_path}")


if __name__ == "__main__":
    main()
