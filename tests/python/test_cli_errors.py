"""Issue 13, CLI: every command, given missing or invalid arguments, exits non-zero with a message a
person can act on (it names the option or file and what was expected), and never crashes.

CASES is the table (docs/cli_errors.md is generated from it by `python3 tests/python/test_cli_errors.py
--markdown --model CKPT --data DATA.npz`: see --help). Each row: id, the arguments (placeholders in braces are files made by the `files`
fixture), the words the message must contain (case-insensitive), and what the row needs beyond the
fixture files ("model": a tiny trained checkpoint, "data": prepared training data; both come from
../shared and skip without it).
"""
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from conftest import run_vmdm  # noqa: E402

# (id, args, words the message must contain, needs)
# The fixture BVH is written by vmdm (SMPL joint names): the "smpl" preset reads it, and `sample
# --keyframes` finds that preset itself, so the cases below that need it read fail where they mean to.
CASES = [
    # top level
    ("no-command", [], ["subcommand"], ()),
    ("unknown-command", ["frobnicate"], ["frobnicate"], ()),
    # prepare
    ("prepare-missing-required", ["prepare"], ["--source", "required"], ()),
    ("prepare-bad-source", ["prepare", "--source", "nope", "--input", "{dir}", "--out", "{out_npz}"], ["--source", "nope"], ()),
    ("prepare-missing-input", ["prepare", "--source", "bvh", "--input", "{missing}", "--out", "{out_npz}"],
     ["{missing}"], ()),
    ("prepare-empty-folder", ["prepare", "--source", "bvh", "--input", "{dir}", "--out", "{out_npz}", "--preset", "smpl",
                              "--no-progress"], ["no .bvh files under {dir}"], ()),
    ("prepare-fps-zero", ["prepare", "--source", "bvh", "--input", "{dir}", "--out", "{out_npz}", "--fps", "0"],
     ["--fps"], ()),
    ("prepare-fps-nan", ["prepare", "--source", "bvh", "--input", "{bvh_dir}", "--out", "{out_npz}", "--fps", "nan",
                          "--preset", "generic"],
     ["--fps"], ()),
    ("prepare-window-1", ["prepare", "--source", "bvh", "--input", "{dir}", "--out", "{out_npz}", "--window", "1"],
     ["--window"], ()),
    ("prepare-stride-text", ["prepare", "--source", "bvh", "--input", "{dir}", "--out", "{out_npz}", "--stride", "abc"],
     ["--stride", "abc"], ()),
    ("prepare-test-fraction-2", ["prepare", "--source", "bvh", "--input", "{dir}", "--out", "{out_npz}",
                                 "--test-fraction", "2"], ["--test-fraction"], ()),
    ("prepare-bad-preset", ["prepare", "--source", "bvh", "--input", "{bvh_dir}", "--out", "{out_npz}",
                            "--preset", "nopreset", "--no-progress"], ["nopreset"], ()),
    ("prepare-bad-labels-json", ["prepare", "--source", "bvh", "--input", "{bvh_dir}", "--out", "{out_npz}",
                                 "--labels", "{text}", "--no-progress"], ["--labels"], ()),
    ("prepare-unwritable-out", ["prepare", "--source", "bvh", "--input", "{bvh_dir}", "--out", "{unwritable}",
                                "--preset", "smpl", "--no-progress"], ["{unwritable}"], ()),
    # merge
    ("merge-no-inputs", ["merge", "--out", "{out_npz}"], ["inputs", "required"], ()),
    ("merge-missing-file", ["merge", "{missing}", "--out", "{out_npz}"], ["{missing}"], ()),
    ("merge-text-file", ["merge", "{text}", "{text}", "--out", "{out_npz}"], ["{text}"], ()),
    ("merge-wrong-npz", ["merge", "{other_npz}", "{other_npz}", "--out", "{out_npz}"], ["{other_npz}"], ()),
    ("merge-directory", ["merge", "{dir}", "--out", "{out_npz}"], ["{dir}"], ()),
    # info
    ("info-missing-arg", ["info"], ["FILE", "required"], ()),
    ("info-missing-file", ["info", "{missing}"], ["{missing}"], ()),
    ("info-directory", ["info", "{dir}"], ["{dir}"], ()),
    ("info-text-file", ["info", "{text}"], ["{text}"], ()),
    ("info-truncated-npz", ["info", "{truncated_npz}"], ["{truncated_npz}"], ()),
    ("info-fake-pt", ["info", "{fake_pt}"], ["{fake_pt}"], ()),
    ("info-fake-bvh", ["info", "{fake_bvh}"], ["{fake_bvh}"], ()),
    # train
    ("train-missing-required", ["train"], ["--data", "required"], ()),
    ("train-missing-data", ["train", "--data", "{missing}", "--out", "{out_dir}"], ["--data", "{missing}"], ()),
    ("train-data-directory", ["train", "--data", "{dir}", "--out", "{out_dir}"], ["--data", "{dir}"], ()),
    ("train-data-text", ["train", "--data", "{text}", "--out", "{out_dir}", "--no-progress"], ["{text}"], ()),
    ("train-data-wrong-npz", ["train", "--data", "{other_npz}", "--out", "{out_dir}", "--no-progress"],
     ["{other_npz}"], ()),
    ("train-steps-negative", ["train", "--data", "{data}", "--out", "{out_dir}", "--steps", "-1"], ["--steps"], ("data",)),
    ("train-steps-zero", ["train", "--data", "{data}", "--out", "{out_dir}", "--steps", "0"], ["--steps"], ("data",)),
    ("train-batch-zero", ["train", "--data", "{data}", "--out", "{out_dir}", "--batch", "0"], ["--batch"], ("data",)),
    ("train-lr-nan", ["train", "--data", "{data}", "--out", "{out_dir}", "--lr", "nan"], ["--lr"], ("data",)),
    ("train-lr-negative", ["train", "--data", "{data}", "--out", "{out_dir}", "--lr", "-0.1"], ["--lr"], ("data",)),
    ("train-cond-dropout-2", ["train", "--data", "{data}", "--out", "{out_dir}", "--cond-dropout", "2"],
     ["--cond-dropout"], ("data",)),
    ("train-bad-rep", ["train", "--data", "{data}", "--out", "{out_dir}", "--rep", "xyz", "--no-progress"],
     ["xyz"], ("data",)),
    ("train-bad-objective", ["train", "--data", "{data}", "--out", "{out_dir}", "--objective", "foo", "--no-progress"],
     ["foo"], ("data",)),
    ("train-bad-preset", ["train", "--data", "{data}", "--out", "{out_dir}", "--preset", "huge", "--no-progress"],
     ["huge"], ("data",)),
    ("train-unknown-label-field", ["train", "--data", "{data}", "--out", "{out_dir}", "--labels", "mood",
                                   "--no-progress"], ["mood"], ("data",)),
    ("train-bad-precision", ["train", "--data", "{data}", "--out", "{out_dir}", "--precision", "fp8"],
     ["--precision", "fp8"], ("data",)),
    ("train-bad-device", ["train", "--data", "{data}", "--out", "{out_dir}", "--device", "tpu", "--no-progress"],
     ["--device tpu", "expected cpu, cuda or cuda:N"], ("data",)),
    # Debian's CPU-only LibTorch and a CUDA one on a machine without a GPU each say why (issue 28)
    ("train-device-cuda", ["train", "--data", "{data}", "--out", "{out_dir}", "--device", "cuda", "--no-progress"],
     ["--device cuda", "--device cpu"], ("data", "no_gpu")),
    ("train-out-is-file", ["train", "--data", "{data}", "--out", "{text}", "--steps", "1", "--no-progress"],
     ["{text}"], ("data",)),
    # --distributed's tuning options: a NaN or a huge value would reach an undefined float-to-int cast
    ("train-dist-timeout-nan", ["train", "--data", "{data}", "--out", "{out_dir}", "--dist-timeout", "nan"],
     ["--dist-timeout"], ("data",)),
    ("train-dist-timeout-negative", ["train", "--data", "{data}", "--out", "{out_dir}", "--dist-timeout", "-5"],
     ["--dist-timeout"], ("data",)),
    ("train-dist-timeout-huge", ["train", "--data", "{data}", "--out", "{out_dir}", "--dist-timeout", "1e300"],
     ["--dist-timeout"], ("data",)),
    ("train-bucket-mb-nan", ["train", "--data", "{data}", "--out", "{out_dir}", "--bucket-mb", "nan"],
     ["--bucket-mb"], ("data",)),
    ("train-bucket-mb-negative", ["train", "--data", "{data}", "--out", "{out_dir}", "--bucket-mb", "-1"],
     ["--bucket-mb"], ("data",)),
    ("train-bucket-mb-huge", ["train", "--data", "{data}", "--out", "{out_dir}", "--bucket-mb", "1e30"],
     ["--bucket-mb"], ("data",)),
    ("train-stats-json-unwritable", ["train", "--data", "{data}", "--out", "{out_dir}", "--steps", "1", "--preset", "tiny",
                                     "--no-plot", "--no-progress", "--stats-json", "{unwritable}"], ["{unwritable}"], ("data",)),
    # sample
    ("sample-missing-required", ["sample"], ["--model", "required"], ()),
    ("sample-missing-model", ["sample", "--model", "{missing}", "--out", "{out_npz}"], ["--model", "{missing}"], ()),
    ("sample-model-directory", ["sample", "--model", "{dir}", "--out", "{out_npz}"], ["--model", "{dir}"], ()),
    ("sample-fake-model", ["sample", "--model", "{fake_pt}", "--out", "{out_npz}", "--no-progress"], ["{fake_pt}"], ()),
    ("sample-npz-as-model", ["sample", "--model", "{other_npz}", "--out", "{out_npz}", "--no-progress"],
     ["{other_npz}"], ()),
    ("sample-num-zero", ["sample", "--model", "{model}", "--out", "{out_npz}", "--num", "0"], ["--num"], ("model",)),
    ("sample-num-negative", ["sample", "--model", "{model}", "--out", "{out_npz}", "--num", "-3"], ["--num"], ("model",)),
    ("sample-steps-negative", ["sample", "--model", "{model}", "--out", "{out_npz}", "--steps", "-1"],
     ["--steps"], ("model",)),
    ("sample-steps-zero", ["sample", "--model", "{model}", "--out", "{out_npz}", "--steps", "0"], ["--steps"], ("model",)),
    ("sample-steps-text", ["sample", "--model", "{model}", "--out", "{out_npz}", "--steps", "many"],
     ["--steps", "many"], ("model",)),
    ("sample-guidance-nan", ["sample", "--model", "{model}", "--out", "{out_npz}", "--guidance", "nan"],
     ["--guidance"], ("model",)),
    ("sample-guidance-inf", ["sample", "--model", "{model}", "--out", "{out_npz}", "--guidance", "inf"],
     ["--guidance"], ("model",)),
    ("sample-eta-nan", ["sample", "--model", "{model}", "--out", "{out_npz}", "--eta", "nan"], ["--eta"], ("model",)),
    ("sample-smooth-negative", ["sample", "--model", "{model}", "--out", "{out_npz}", "--smooth", "-1"],
     ["--smooth"], ("model",)),
    ("sample-predicted-contacts-long", ["sample", "--model", "{model}", "--out", "{out_npz}", "--frames", "200",
                                        "--predicted-contacts"], ["--predicted-contacts", "one window"], ("model",)),
    ("sample-frames-zero", ["sample", "--model", "{model}", "--out", "{out_npz}", "--frames", "0"],
     ["--frames"], ("model",)),
    ("sample-overlap-negative", ["sample", "--model", "{model}", "--out", "{out_npz}", "--overlap", "-2",
                                 "--frames", "200", "--no-progress"], ["--overlap"], ("model",)),
    ("sample-resample-zero", ["sample", "--model", "{model}", "--out", "{out_npz}", "--resample", "0"],
     ["--resample"], ("model",)),
    ("sample-bad-sampler", ["sample", "--model", "{model}", "--out", "{out_npz}", "--sampler", "euler", "--no-progress"],
     ["euler"], ("model",)),
    ("sample-unknown-label-value", ["sample", "--model", "{model}", "--out", "{out_npz}", "--label", "content=moonwalk",
                                    "--no-progress"], ["moonwalk"], ("model",)),
    ("sample-unknown-label-field", ["sample", "--model", "{model}", "--out", "{out_npz}", "--label", "mood=happy",
                                    "--no-progress"], ["mood"], ("model",)),
    ("sample-label-no-equals", ["sample", "--model", "{model}", "--out", "{out_npz}", "--label", "walk",
                                "--no-progress"], ["walk"], ("model",)),
    ("sample-bad-schedule", ["sample", "--model", "{model}", "--out", "{out_npz}", "--schedule", "x:content=walk",
                             "--no-progress"], ["x:content=walk"], ("model",)),
    # schedules: entries strictly increasing and inside the motion (the parser once sorted them and
    # took entries past the end)
    ("sample-schedule-not-increasing", ["sample", "--model", "{model}", "--out", "{out_npz}", "--frames", "200", "--schedule",
                                        "0:content=walk,100:content=run,50:content=walk", "--no-progress"],
     ["--schedule", "'50:content=walk'", "frames must increase", "frame 50 follows frame 100"], ("model",)),
    ("sample-schedule-past-end", ["sample", "--model", "{model}", "--out", "{out_npz}", "--frames", "200", "--schedule",
                                  "0:content=walk,500:content=run", "--no-progress"],
     ["--schedule", "'500:content=run'", "past the motion's end (200 frames)"], ("model",)),
    ("sample-bad-key-frames", ["sample", "--model", "{model}", "--out", "{out_npz}", "--keyframes", "{bvh}",
                               "--key-frames", "a,b", "--no-progress"], ["--key-frames", "a,b"], ("model",)),
    # 0,45,0 once collapsed to the single key {0} (the first and last frame compared equal)
    ("sample-key-frames-not-increasing", ["sample", "--model", "{model}", "--out", "{out_npz}", "--keyframes", "{bvh}",
                                          "--key-frames", "0,45,0", "--no-progress"],
     ["--key-frames", "0,45,0", "increasing", "0 follows 45"], ("model",)),
    ("sample-key-frames-negative", ["sample", "--model", "{model}", "--out", "{out_npz}", "--keyframes", "{bvh}",
                                    "--key-frames=-5,10", "--no-progress"], ["--key-frames", "-5 is negative"], ("model",)),
    ("sample-keyframes-missing", ["sample", "--model", "{model}", "--out", "{out_npz}", "--keyframes", "{missing}",
                                  "--no-progress"], ["{missing}"], ("model",)),
    ("sample-path-missing", ["sample", "--model", "{model}", "--out", "{out_npz}", "--path", "{missing}",
                             "--no-progress"], ["--path", "{missing}"], ("model",)),
    ("sample-path-not-numbers", ["sample", "--model", "{model}", "--out", "{out_npz}", "--path", "{text}",
                                 "--no-progress"], ["--path"], ("model",)),
    ("sample-keep-joints-bad", ["sample", "--model", "{model}", "--out", "{out_npz}", "--keep-joints", "nose",
                                "--source", "{bvh}", "--no-progress"], ["nose"], ("model",)),
    ("sample-keep-joints-no-source", ["sample", "--model", "{model}", "--out", "{out_npz}", "--keep-joints", "legs",
                                      "--no-progress"], ["--source"], ("model",)),
    ("sample-bad-out-extension", ["sample", "--model", "{model}", "--out", "{out_txt}", "--no-progress"],
     ["--out"], ("model",)),
    ("sample-unwritable-out", ["sample", "--model", "{model}", "--out", "{unwritable}", "--steps", "2",
                               "--no-progress"], ["{unwritable}"], ("model",)),
    ("sample-out-directory", ["sample", "--model", "{model}", "--out", "{dir}", "--steps", "2", "--no-progress"],
     ["{dir}"], ("model",)),
    ("sample-bad-device", ["sample", "--model", "{model}", "--out", "{out_npz}", "--device", "tpu", "--no-progress"],
     ["--device tpu", "expected cpu, cuda or cuda:N"], ("model",)),
    ("sample-device-cuda", ["sample", "--model", "{model}", "--out", "{out_npz}", "--device", "cuda", "--no-progress"],
     ["--device cuda", "--device cpu"], ("model", "no_gpu")),
    ("sample-device-cuda-index", ["sample", "--model", "{model}", "--out", "{out_npz}", "--device", "cuda:7", "--no-progress"],
     ["--device cuda:7"], ("model", "no_gpu")),
    # serve (every case must fail before the server would start listening)
    ("serve-socket-is-a-file", ["serve", "--socket", "{text}"], ["{text}", "not a socket"], ()),
    ("serve-socket-folder-is-a-file", ["serve", "--socket", "{unwritable}"], ["{text}", "not a folder"], ()),
    ("serve-socket-too-long", ["serve", "--socket", "/tmp/" + "s" * 120 + ".sock"], ["--socket", "107", "characters"], ()),
    ("serve-socket-folder-open", ["serve", "--socket", "{open_dir}/s.sock"], ["{open_dir}", "mode 755", "chmod 700"], ()),
    ("serve-missing-warm-up", ["serve", "--socket", "{private_dir}/s.sock", "--warm-up", "{missing}"], ["--warm-up", "{missing}"], ()),
    ("serve-fake-warm-up", ["serve", "--socket", "{private_dir}/s.sock", "--warm-up", "{fake_pt}"], ["{fake_pt}", "--warm-up"], ()),
    ("serve-idle-exit-negative", ["serve", "--idle-exit", "-1"], ["--idle-exit", "[0, 1e+06]"], ()),
    ("serve-request-timeout-zero", ["serve", "--request-timeout", "0"], ["--request-timeout", "(0, 3600]"], ()),
    # train-evaluator
    ("train-evaluator-missing-required", ["train-evaluator"], ["--data", "required"], ()),
    ("train-evaluator-missing-data", ["train-evaluator", "--data", "{missing}", "--out", "{out_pt}"],
     ["--data", "{missing}"], ()),
    ("train-evaluator-wrong-npz", ["train-evaluator", "--data", "{other_npz}", "--out", "{out_pt}", "--quiet"],
     ["{other_npz}"], ()),
    ("train-evaluator-steps-zero", ["train-evaluator", "--data", "{data}", "--out", "{out_pt}", "--steps", "0"],
     ["--steps"], ("data",)),
    ("train-evaluator-batch-negative", ["train-evaluator", "--data", "{data}", "--out", "{out_pt}", "--batch", "-4"],
     ["--batch"], ("data",)),
    ("train-evaluator-dropout-2", ["train-evaluator", "--data", "{data}", "--out", "{out_pt}", "--dropout", "2"],
     ["--dropout"], ("data",)),
    ("train-evaluator-unknown-head", ["train-evaluator", "--data", "{data}", "--out", "{out_pt}", "--heads", "mood",
                                      "--quiet"], ["mood"], ("data",)),
    # eval
    ("eval-missing-required", ["eval"], ["--model", "required"], ()),
    ("eval-missing-evaluator", ["eval", "--model", "{model}", "--evaluator", "{missing}", "--data", "{data}"],
     ["--evaluator", "{missing}"], ("model", "data")),
    ("eval-fake-evaluator", ["eval", "--model", "{model}", "--evaluator", "{fake_pt}", "--data", "{data}",
                             "--no-progress"], ["{fake_pt}"], ("model", "data")),
    ("eval-model-as-evaluator", ["eval", "--model", "{model}", "--evaluator", "{model}", "--data", "{data}",
                                 "--no-progress"], ["{model}"], ("model", "data")),
    ("eval-device-cuda", ["eval", "--model", "{model}", "--evaluator", "{fake_pt}", "--data", "{data}", "--device", "cuda",
                          "--no-progress"], ["--device cuda", "--device cpu"], ("model", "data", "no_gpu")),
    ("eval-num-zero", ["eval", "--model", "{model}", "--evaluator", "{fake_pt}", "--data", "{data}", "--num", "0"],
     ["--num"], ("model", "data")),
    ("eval-k-zero", ["eval", "--model", "{model}", "--evaluator", "{fake_pt}", "--data", "{data}", "--k", "0"],
     ["--k"], ("model", "data")),
    ("eval-guidance-nan", ["eval", "--model", "{model}", "--evaluator", "{fake_pt}", "--data", "{data}",
                           "--guidance", "nan"], ["--guidance"], ("model", "data")),
    # retarget
    ("retarget-missing-required", ["retarget"], ["--input", "required"], ()),
    ("retarget-missing-input", ["retarget", "--input", "{missing}", "--preset", "generic", "--out", "{out_npz}"],
     ["--input", "{missing}"], ()),
    ("retarget-fake-bvh", ["retarget", "--input", "{fake_bvh}", "--preset", "generic", "--out", "{out_npz}"],
     ["{fake_bvh}"], ()),
    ("retarget-text-input", ["retarget", "--input", "{text}", "--preset", "generic", "--out", "{out_npz}"],
     ["{text}"], ()),
    ("retarget-bad-preset", ["retarget", "--input", "{bvh}", "--preset", "nopreset", "--out", "{out_npz}"],
     ["nopreset"], ()),
    ("retarget-preset-not-json", ["retarget", "--input", "{bvh}", "--preset", "{text_json}", "--out", "{out_npz}"],
     ["{text_json}"], ()),
    ("retarget-length-scale-zero", ["retarget", "--input", "{bvh}", "--preset", "generic", "--out", "{out_npz}",
                                    "--length-scale", "0"], ["length"], ()),
    ("retarget-length-scale-nan", ["retarget", "--input", "{bvh}", "--preset", "generic", "--out", "{out_npz}",
                                   "--length-scale", "nan"], ["length"], ()),
    ("retarget-bad-out-extension", ["retarget", "--input", "{bvh}", "--preset", "generic", "--out", "{out_txt}"],
     ["--out"], ()),
    ("retarget-unwritable-out", ["retarget", "--input", "{bvh}", "--preset", "smpl", "--out", "{unwritable}"],
     ["{unwritable}"], ()),
    ("retarget-out-directory", ["retarget", "--input", "{bvh}", "--preset", "generic", "--out", "{dir}"],
     ["{dir}"], ()),
    # bench
    ("bench-no-subcommand", ["bench"], ["subcommand"], ()),
    ("bench-unknown-subcommand", ["bench", "gpu"], ["gpu"], ()),
    # export
    ("export-missing-required", ["export"], ["--model", "required"], ()),
    ("export-missing-model", ["export", "--model", "{missing}", "--out", "{out_pt}"], ["--model", "{missing}"], ()),
    ("export-fake-model", ["export", "--model", "{fake_pt}", "--out", "{out_pt}"], ["{fake_pt}"], ()),
    ("export-unwritable-out", ["export", "--model", "{model}", "--out", "{unwritable}"], ["{unwritable}"], ("model",)),
    ("export-out-directory", ["export", "--model", "{model}", "--out", "{dir}"], ["{dir}"], ("model",)),
]

# Signs of a crash rather than an error message.
CRASH_SIGNS = ["terminate called", "Aborted", "Segmentation fault", "core dumped", "Traceback (most recent call last)",
               "what():", "Exception raised from", "frame #0"]


@pytest.fixture(scope="session")
def files(tmp_path_factory):
    return make_files(tmp_path_factory.mktemp("cli_errors"))


def make_files(d):
    """Files of the wrong kind, missing paths and unwritable outputs for the CASES placeholders, in folder d."""
    d = pathlib.Path(d)
    (d / "empty_dir").mkdir()
    (d / "private_dir").mkdir(mode=0o700)  # a socket's folder `vmdm serve` accepts
    (d / "open_dir").mkdir()
    (d / "open_dir").chmod(0o755)
    text = d / "notes.txt"
    text.write_text("this is not a motion file\n1 2 three\n")
    (d / "preset.json").write_text("{not json")
    (d / "fake.pt").write_bytes(b"PK\x03\x04 definitely not a checkpoint" * 4)
    (d / "fake.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    np.savez(d / "other.npz", weights=np.arange(12.0).reshape(3, 4))
    good = (d / "other.npz").read_bytes()
    (d / "truncated.npz").write_bytes(good[: len(good) // 2])
    bvh_dir = d / "bvh"
    bvh_dir.mkdir()
    from vmdm import _core
    F = 80  # more than one 64-frame training window, so `prepare` gets as far as writing
    poses = np.zeros((F, 24, 3))
    poses[:, 1, 0] = np.linspace(-0.5, 0.5, F)
    trans = np.zeros((F, 3))
    trans[:, 1] = 0.9
    trans[:, 2] = np.linspace(0, 1, F)
    _core.write_bvh(str(bvh_dir / "walk.bvh"), poses, trans, 30.0)
    # Root may write anywhere, so "unwritable" is a path below a regular file.
    return {
        "dir": str(d / "empty_dir"), "private_dir": str(d / "private_dir"), "open_dir": str(d / "open_dir"), "text": str(text), "text_json": str(d / "preset.json"),
        "fake_pt": str(d / "fake.pt"), "fake_bvh": str(d / "fake.bvh"), "other_npz": str(d / "other.npz"),
        "truncated_npz": str(d / "truncated.npz"), "bvh": str(bvh_dir / "walk.bvh"), "bvh_dir": str(bvh_dir),
        "missing": str(d / "does_not_exist.npz"), "unwritable": str(text) + "/out.npz",
        "out_npz": str(d / "out" / "result.npz"), "out_txt": str(d / "result.txt"), "out_pt": str(d / "out.pt"),
        "out_dir": str(d / "run"),
    }


def gpu_visible():
    p = subprocess.run(["sh", "-c", "nvidia-smi -L 2>/dev/null | grep -q '^GPU'"])
    return p.returncode == 0


def fill(args, values):
    return [re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], a) for a in args]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_cli_error(case, files, request):
    name, args, words, needs = case
    values = dict(files)
    if "model" in needs:
        values["model"] = str(request.getfixturevalue("tiny_model"))
    if "data" in needs:
        values["data"] = str(request.getfixturevalue("bandai_data"))
    if "no_gpu" in needs and gpu_visible():
        pytest.skip("this machine has a GPU: --device cuda may run")
    p = run_vmdm(*fill(args, values), check=False, timeout=300)
    out = p.stdout + p.stderr
    assert p.returncode > 0, f"{name}: exit code {p.returncode} (expected an error exit, not success or a signal):\n{out}"
    for sign in CRASH_SIGNS:
        assert sign not in out, f"{name}: looks like a crash ({sign!r}):\n{out}"
    for w in fill(words, values):
        assert w.lower() in out.lower(), f"{name}: the message does not name {w!r}:\n{out}"
    # Nothing was written where the command failed.
    assert not os.path.exists(values["out_npz"]) and not os.path.exists(values["out_pt"])


def test_a_bad_thread_count_in_the_environment_names_the_variable(files):
    """VMDM_NUM_THREADS=abc was silently ignored; now the CLI and the Python module refuse it."""
    import subprocess

    from conftest import BUILD_PY, VMDM
    env = dict(os.environ, VMDM_NUM_THREADS="abc", PYTHONPATH=str(BUILD_PY))
    p = subprocess.run([str(VMDM), "retarget", "--input", files["bvh"], "--preset", "smpl", "--out", files["out_npz"]],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode > 0 and "VMDM_NUM_THREADS='abc'" in p.stderr and "expected" in p.stderr, p.stderr
    assert not os.path.exists(files["out_npz"])
    p = subprocess.run([sys.executable, "-c", "import vmdm"], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode != 0 and "VMDM_NUM_THREADS='abc'" in p.stderr, p.stderr


KNOWN_COMMANDS = ("prepare", "merge", "info", "train", "sample", "serve", "train-evaluator", "eval", "retarget", "bench", "export")
EXIT_CODES = {
    1: "the command ran and stopped at the error",
    2: "unknown command",
    105: "an option's value failed its check (CLI11 ValidationError)",
    106: "a required option or argument is missing (CLI11 RequiredError)",
}


def markdown(rows, command_line, skipped=()):
    """docs/cli_errors.md: one section per command, each case as the command typed and what vmdm
    printed. rows: (id, command ("vmdm" for the top level), command line, exit code, message lines, words
    the test checks)."""
    out = ["# What `vmdm` says when it is given wrong arguments", "",
           "Every case of `tests/python/test_cli_errors.py` (the test checks each exits with an error status, "
           "prints no crash or backtrace, names the words listed and writes no output file), as `vmdm` answers it. "
           "Generated by", "", f"    {command_line}", "",
           "`$TMP` is the folder of fixture files (a text file `notes.txt`, a corrupt `fake.pt`, a BVH written by "
           "vmdm in `bvh/walk.bvh`, ...), `MODEL` a tiny trained checkpoint, `DATA` prepared training data, "
           "`$REPO` the source tree. Exit status: "
           + "; ".join(f"{code}: {what}" for code, what in EXIT_CODES.items()) + ".", ""]
    if skipped:
        out += [f"Not run here (no --model/--data given): {', '.join(skipped)}.", ""]
    commands = list(dict.fromkeys(row[1] for row in rows))
    out += ["Commands: " + ", ".join(f"[{c}](#{c})" for c in commands) + ".", ""]
    for command in commands:
        out += [f"## {command}", ""]
        for name, _, cmd, rc, msg, words in (row for row in rows if row[1] == command):
            checks = ", ".join(f"`{w}`" for w in words)
            out += [f"**{name}** (exit {rc}; names {checks})", "", "```console", f"$ {cmd}", *msg, "```", ""]
    return "\n".join(out)


def main(argv=None):
    import argparse
    import shlex
    import tempfile

    ap = argparse.ArgumentParser(description="Runs every case of CASES and prints docs/cli_errors.md (markdown) to stdout.")
    ap.add_argument("--markdown", action="store_true", required=True, help="print the markdown (the only mode)")
    ap.add_argument("--model", help="a trained checkpoint for the cases that need one (any vmdm train output, e.g. "
                                    "`vmdm train --preset tiny --steps 20`); without it those cases are left out")
    ap.add_argument("--data", help="training data from `vmdm prepare` for the cases that need it; without it those "
                                   "cases are left out")
    a = ap.parse_args(argv)
    extra = {k: str(pathlib.Path(v).resolve()) for k, v in (("model", a.model), ("data", a.data)) if v}
    for k, v in extra.items():
        if not os.path.isfile(v):
            ap.error(f"--{k} {v}: no such file")
    root = str(pathlib.Path(__file__).resolve().parents[2])
    command_line = "python3 tests/python/test_cli_errors.py --markdown" + "".join(f" --{k} {k.upper()}" for k in extra)

    with tempfile.TemporaryDirectory() as tmp:
        values = make_files(tmp)
        values.update(extra)
        if not gpu_visible():
            values["no_gpu"] = ""

        def shown(text):
            for k, v in extra.items():
                text = text.replace(v, k.upper())
            return text.replace(tmp, "$TMP").replace(root, "$REPO")

        rows, skipped = [], []
        for name, args, words, needs in CASES:
            if any(n not in values for n in needs):
                skipped.append(name)
                continue
            filled = fill(args, values)
            p = run_vmdm(*filled, check=False, timeout=300)
            text = p.stderr if p.stderr.strip() else p.stdout
            msg = [shown(line.rstrip()) for line in text.splitlines() if line.strip()]
            command = args[0] if args and args[0] in KNOWN_COMMANDS else "vmdm"
            rows.append((name, command, shown(shlex.join(["vmdm", *filled])), p.returncode, msg, [shown(w) for w in fill(words, values)]))
    sys.stdout.write(markdown(rows, command_line, skipped))


if __name__ == "__main__":
    main()
