"""Plots (matplotlib, headless).  Also a command: ``python3 plots.py loss LOG.jsonl OUT.png``.

Kept free of ``vmdm._core`` so the C++ trainer can call it with the system Python alone.
"""
import json
import sys


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def loss_curve(log_path, out_path, smooth=50):
    """Draws every loss term of a training log (JSON lines) against the step, raw and smoothed."""
    rows = [json.loads(line) for line in open(log_path) if line.strip()]
    if not rows:
        raise ValueError(f"{log_path}: empty training log")
    keys = [k for k in rows[0] if k not in ("step", "elapsed_s")]
    plt = _pyplot()
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 2.2 * len(keys)), sharex=True, squeeze=False)
    steps = [r["step"] for r in rows]
    for ax, key in zip(axes[:, 0], keys):
        values = [r.get(key, float("nan")) for r in rows]
        ax.plot(steps, values, lw=0.5, alpha=0.35, color="C0")
        k = max(1, min(smooth, len(values) // 10 or 1))
        running = [sum(values[max(0, i - k + 1): i + 1]) / len(values[max(0, i - k + 1): i + 1]) for i in range(len(values))]
        ax.plot(steps, running, lw=1.5, color="C1", label=f"mean of {k}")
        ax.set_ylabel(key)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("step")
    fig.suptitle(str(log_path))
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


def main(argv):
    if len(argv) != 4 or argv[1] != "loss":
        print("usage: plots.py loss LOG.jsonl OUT.png", file=sys.stderr)
        return 2
    loss_curve(argv[2], argv[3])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
