"""Plots (matplotlib, headless).  Also commands: ``python3 plots.py loss LOG.jsonl OUT.png`` and
``python3 plots.py compare OUT.png LABEL=LOG.jsonl ...`` (one loss term of several runs on one plot).

Kept free of ``vmdm._core`` so the C++ trainer can call it with the system Python alone.
"""
import json
import sys


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def running_mean(values, k):
    """Mean of each value and up to k - 1 before it, in one pass."""
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v
        if i >= k:
            total -= values[i - k]
        out.append(total / min(i + 1, k))
    return out


def loss_curve(log_path, out_path, smooth=50):
    """Draws every loss term of a training log (JSON lines), and its learning rate, against the step, raw and
    smoothed; where the log has the held-out probe's terms, they are drawn on their term's panel."""
    rows = [json.loads(line) for line in open(log_path) if line.strip()]
    if not rows:
        raise ValueError(f"{log_path}: empty training log")
    probes = ("heldout_", "fit_")  # the held-out probe's terms (TrainConfig::heldout_every), drawn on their term's panel
    keys = [k for k in rows[0] if k not in ("step", "elapsed_s") and not k.startswith(probes)]
    plt = _pyplot()
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 2.2 * len(keys)), sharex=True, squeeze=False)
    steps = [r["step"] for r in rows]
    for ax, key in zip(axes[:, 0], keys):
        values = [r.get(key, float("nan")) for r in rows]
        ax.plot(steps, values, lw=0.5, alpha=0.35, color="C0")
        k = max(1, min(smooth, len(values) // 10 or 1))
        ax.plot(steps, running_mean(values, k), lw=1.5, color="C1", label=f"mean of {k}")
        for colour, prefix, name in (("C2", "heldout_", "test windows"), ("C3", "fit_", "training windows")):
            probed = [(r["step"], r[prefix + key]) for r in rows if prefix + key in r]
            if probed:
                ax.plot(*zip(*probed), "o-", ms=3, lw=1, color=colour, label=f"fixed {name}, no dropout")
        ax.set_ylabel(key)
        if min(values) < max(values):  # a constant (the lr without a schedule) has no log range
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("step")
    fig.suptitle(str(log_path))
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


def compare_losses(logs, out_path, key="total", smooth=100):
    """One loss term of several runs against the step on one plot, raw and as a running mean;
    `logs` maps a label to a training log (JSON lines). Returns {label: mean of the last `smooth` steps}."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    tail = {}
    for i, (label, path) in enumerate(logs.items()):
        rows = [json.loads(line) for line in open(path) if line.strip()]
        rows = [r for r in rows if key in r]
        if not rows:
            raise ValueError(f"{path}: no '{key}' values in this training log")
        steps, values = [r["step"] for r in rows], [r[key] for r in rows]
        k = max(1, min(smooth, len(values)))
        tail[label] = sum(values[-k:]) / k
        ax.plot(steps, values, lw=0.4, alpha=0.25, color=f"C{i}")
        ax.plot(steps, running_mean(values, k), lw=1.6, color=f"C{i}", label=f"{label} (mean of {k})")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel(key)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return tail


def main(argv):
    if len(argv) == 4 and argv[1] == "loss":
        loss_curve(argv[2], argv[3])
        return 0
    if len(argv) >= 4 and argv[1] == "compare" and all("=" in a for a in argv[3:]):
        tail = compare_losses(dict(a.split("=", 1) for a in argv[3:]), argv[2])
        print(json.dumps(tail))
        return 0
    print("usage: plots.py loss LOG.jsonl OUT.png | plots.py compare OUT.png LABEL=LOG.jsonl ...", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))


# --- stick-figure previews ---------------------------------------------------------------------

SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)


def stick_figure_video(motions, out_path, titles=None, fps=30, spacing=1.5):
    """Renders motions (each (F, 24, 3) joint positions, vMDM axes: Y up) side by side as a 3-D stick
    figure animation; ``.gif`` (Pillow) or ``.mp4`` (ffmpeg) by the extension. Returns out_path."""
    import numpy as np
    plt = _pyplot()
    from matplotlib import animation

    motions = [np.asarray(m, dtype=float) for m in motions]
    frames = min(len(m) for m in motions)
    fig = plt.figure(figsize=(3.2 * len(motions), 3.6))
    axes, lines = [], []
    for i, m in enumerate(motions):
        ax = fig.add_subplot(1, len(motions), i + 1, projection="3d")
        # vMDM (x, y, z) with Y up -> plot (x, z, y) so the figure stands upright; the view follows
        # the pelvis (a 2 m box around it) and the pelvis path is drawn on the floor.
        ax.set_zlim(0, 2.0)
        ax.plot(m[:, 0, 0], m[:, 0, 2], np.zeros(len(m)), lw=0.8, color="0.6")
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=15, azim=-60)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
        if titles:
            ax.set_title(titles[i], fontsize=9)
        segs = [ax.plot([], [], [], lw=2, color="C0" if j not in (1, 4, 7, 10, 13, 16, 18, 20, 22) else "C3")[0]
                for j in range(1, 24)]
        axes.append(ax)
        lines.append(segs)

    def draw(f):
        out = []
        for ax, m, segs in zip(axes, motions, lines):
            p = m[f]
            ax.set_xlim(p[0, 0] - 1.0, p[0, 0] + 1.0)
            ax.set_ylim(p[0, 2] - 1.0, p[0, 2] + 1.0)
            for j, seg in zip(range(1, 24), segs):
                a, b = p[SMPL_PARENTS[j]], p[j]
                seg.set_data_3d([a[0], b[0]], [a[2], b[2]], [a[1], b[1]])
                out.append(seg)
        return out

    anim = animation.FuncAnimation(fig, draw, frames=frames, interval=1000 / fps, blit=False)
    if str(out_path).endswith(".mp4"):
        anim.save(out_path, writer=animation.FFMpegWriter(fps=fps))
    else:
        anim.save(out_path, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)
    return out_path
