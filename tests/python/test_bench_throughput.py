"""`vmdm bench train` throughput accounting (issue 28): the FLOPs per step follow the bench README's
formula, the achieved GFLOP/s and the fractions are computed against the peaks measured in the same
run, and the bf16 fraction is left out exactly where the CPU has no bf16 products."""
import json

from conftest import run_vmdm


def forward_flops(B, F, d, layers, ffn, D):
    """bench/README.md: L·(S·(8d² + 4df) + 4S²d) + 4FDd + 4d² per sample, S = F + 1 tokens."""
    S = F + 1
    return B * (layers * (S * (8 * d * d + 4 * d * ffn) + 4 * S * S * d) + 4 * F * D * d + 4 * d * d)


def test_bench_train_reports_gflops_and_peak_fractions():
    r = run_vmdm("bench", "train", "--presets", "tiny", "--precisions", "fp32", "--steps", "2", "--batch", "8",
                 "--no-reference", "--json")
    out = json.loads(r.stdout)
    case = out["cases"]["tiny_batch8_fp32"]
    # The bench trains rp6jr (root slot + 24 joints, 6 numbers each: D = 150) with the tiny preset
    # (latent 64, 2 layers, FFN 128) on 64-frame windows; a step is 3 forward passes' products.
    expected = 3 * forward_flops(8, 64, 64, 2, 128, 25 * 6)
    assert abs(case["gflop_per_step"] * 1e9 - expected) < 1e-6 * expected, (case["gflop_per_step"], expected)
    assert abs(case["network_gflops"] - case["gflop_per_step"] / case["seconds_per_step"]) < 1e-6 * case["network_gflops"]
    peaks = out["gemm"]["tiny"]
    assert peaks["fp32_peak_gflops"] == max(peaks["peak_gflops"]["onednn_fp32"], peaks["peak_gflops"]["openblas_fp32"])
    assert abs(case["fraction_of_fp32_peak"] - case["network_gflops"] / peaks["fp32_peak_gflops"]) < 1e-9
    assert 0 < case["fraction_of_fp32_peak"] < 1.5  # products alone bound a whole step (1.5: timing noise at tiny sizes)
    if peaks["bf16_peak_gflops"] is None:
        assert case["fraction_of_bf16_peak"] is None and peaks["kernels"]["bf16"].startswith("none")
    else:
        assert abs(case["fraction_of_bf16_peak"] - case["network_gflops"] / peaks["bf16_peak_gflops"]) < 1e-9
    # The optimizer step timed both ways (the bench fails if the fused step refuses LibTorch's Adam state).
    opt = out["optimizer_step"]["tiny"]
    assert opt["tensors"] > 0 and opt["parameters"] >= opt["tensors"] and opt["fused_ms"] > 0 and opt["libtorch_ms"] > 0
    assert abs(opt["libtorch_over_fused"] - opt["libtorch_ms"] / opt["fused_ms"]) < 1e-9


def test_bench_sample_times_the_served_cli(tiny_model):
    """The CLI fixed-cost case starts `vmdm serve` on a socket in the bench's scratch folder; the
    server refuses a socket folder others can enter, so that folder must be private, or the served
    case silently reports an error instead of a time."""
    r = run_vmdm("bench", "sample", "--presets", "tiny", "--batches", "1", "--samplers", "ddim50", "--precisions", "fp32",
                 "--large-batch", "0", "--no-threads", "--no-reference", "--model", tiny_model, "--json")
    cli = json.loads(r.stdout)["cli_fixed_cost"]
    assert "served_error" not in cli, cli
    assert cli["served_cli_seconds"] > 0 and cli["served_ratio"] == cli["served_cli_seconds"] / cli["api_seconds"]


def test_reference_runs_under_autocast_bf16():
    """The PyTorch reference as a user would speed it up: the network under torch.autocast bf16."""
    import subprocess


    import pytest
    from conftest import ROOT
    if subprocess.run(["/usr/bin/python3", "-c", "import torch"], capture_output=True).returncode != 0:
        pytest.skip("SKIPPED: python3-torch is not installed (the reference is optional)")
    script = ROOT / "bench" / "reference_pytorch.py"
    for mode in (["train", "--steps", "2", "--batch", "4"], ["sample", "--batch", "2", "--total-steps", "2"]):
        for autocast in ("off", "bf16"):
            r = subprocess.run(["/usr/bin/python3", str(script), *mode, "--preset", "tiny", "--autocast", autocast],
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == 0, r.stderr
            out = json.loads(r.stdout.strip().splitlines()[-1])
            assert out["autocast"] == autocast
            assert out.get("network_output_dtype") == ("torch.bfloat16" if autocast == "bf16" else None)
            assert (out.get("steps_per_s") or out.get("samples_per_s")) > 0, out
