"""vmdm.plots.compare_losses: several runs' loss on one plot, and the tail means it reports."""
import json

import pytest

from vmdm import plots


def _log(path, values):
    path.write_text("".join(json.dumps({"step": i + 1, "total": v, "elapsed_s": i}) + "\n" for i, v in enumerate(values)))
    return path


def test_compare_losses_draws_each_run_and_reports_the_tail_mean(tmp_path):
    a = _log(tmp_path / "a.jsonl", [1.0] * 50 + [0.5] * 10)
    b = _log(tmp_path / "b.jsonl", [2.0] * 60)
    out = tmp_path / "cmp.png"
    tail = plots.compare_losses({"before": a, "after": b}, out, smooth=10)
    assert tail == {"before": pytest.approx(0.5), "after": pytest.approx(2.0)}
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plots.running_mean([1, 2, 3, 4], 2) == [1, 1.5, 2.5, 3.5]
    with pytest.raises(ValueError, match="no 'total' values"):
        plots.compare_losses({"empty": _log(tmp_path / "e.jsonl", [])}, tmp_path / "e.png")


def test_loss_curve_draws_the_held_out_probe_on_its_terms_panel(tmp_path, monkeypatch):
    rows = [{"step": i + 1, "elapsed_s": i, "lr": 1e-4, "total": 1.0 / (i + 1)} for i in range(20)]
    for r in rows[4::5]:
        r.update(heldout_total=0.5, fit_total=0.4)
    log = tmp_path / "log.jsonl"
    log.write_text("".join(json.dumps(r) + "\n" for r in rows))
    plt = plots._pyplot()
    calls, real_subplots = [], plt.subplots

    def subplots(n, *a, **k):
        fig, axes = real_subplots(n, *a, **k)
        calls.append((n, axes))
        return fig, axes
    monkeypatch.setattr(plt, "subplots", subplots)
    plots.loss_curve(log, tmp_path / "loss.png")
    (n, axes), = calls
    assert n == 2  # lr and total; the probe's terms are not panels of their own
    labels = [line.get_label() for line in axes[1, 0].get_lines()]
    assert "fixed test windows, no dropout" in labels and "fixed training windows, no dropout" in labels
    probe = next(line for line in axes[1, 0].get_lines() if line.get_label().startswith("fixed test"))
    assert list(probe.get_xdata()) == [5, 10, 15, 20]
    assert (tmp_path / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
