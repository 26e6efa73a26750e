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
