#!/bin/bash
# The GPU path, checked end to end on whatever machine this runs on (issue 28), printing one JSON object:
#     scripts/gpu_check.sh [--preset paper] [--steps 200] [--samples 64] [--tolerance 0.1] [--out FILE]
# With a GPU (nvidia-smi lists one): builds against the CUDA LibTorch of PyPI's torch
# (scripts/setup_torch.sh, in build-cuda/), trains --steps of --preset on --device cuda and the same
# run on the CPU, samples --samples motions on the GPU, and with two GPUs or more runs a 2-rank NCCL
# training; it reports steps/s, samples/s and whether the GPU's loss curve agrees with the CPU's (mean
# total loss over the last half of the steps within --tolerance, relative).
# Without a GPU (the CPU fallback): the same checks on the CPU with the existing build (VMDM_BUILD or
# build/; `make build` if it is missing), the second run on one thread (another reduction order)
# standing in for the CPU reference, and `--device cuda` checked to be refused by name.
# The training data: Bandai-Namco dataset-1 prepared by `vmdm prepare` (VMDM_SHARED or ../shared).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
preset=paper steps=200 samples=64 tolerance=0.1 out=""
while [ $# -gt 0 ]; do
    case "$1" in
        --preset) preset=$2; shift 2 ;;
        --steps) steps=$2; shift 2 ;;
        --samples) samples=$2; shift 2 ;;
        --tolerance) tolerance=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        -h|--help) sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "gpu_check: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
case "$steps$samples" in *[!0-9]*) echo "gpu_check: --steps and --samples take whole numbers" >&2; exit 2 ;; esac
[ "$steps" -ge 2 ] || { echo "gpu_check: --steps must be at least 2" >&2; exit 2; }

gpus=0
if command -v nvidia-smi >/dev/null 2>&1; then gpus=$(nvidia-smi -L 2>/dev/null | grep -c '^GPU' || true); fi
if [ "$gpus" -gt 0 ]; then
    device=cuda
    build=$root/build-cuda
    torch_dir=$(sh "$root/scripts/setup_torch.sh")
    cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Release -DTorch_DIR="$torch_dir" -DPython3_EXECUTABLE=/usr/bin/python3 \
        -DCMAKE_CXX_COMPILER_LAUNCHER=ccache >&2
    cmake --build "$build" -j "$(nproc)" --target vmdm >&2
else
    device=cpu
    build=${VMDM_BUILD:-$root/build}
    [ -x "$build/bin/vmdm" ] || make -C "$root" build >&2
fi
vmdm=$build/bin/vmdm
shared=${VMDM_SHARED:-$root/../shared}
clips=$shared/data/bandai-namco/dataset-1
[ -d "$clips" ] || { echo "gpu_check: $clips not found (set VMDM_SHARED to the folder holding data/)" >&2; exit 1; }

work=$(mktemp -d "${TMPDIR:-/tmp}/vmdm-gpu-check.XXXXXX")
trap 'rm -rf "$work"' EXIT
export VMDM_SERVER=off
"$vmdm" prepare --source bandai-namco --input "$clips" --out "$work/data.npz" --no-progress >/dev/null
train() {  # name device [env...]: trains and writes $work/<name>/{log.jsonl,stats.json}
    local name=$1 dev=$2
    shift 2
    env "$@" "$vmdm" train --data "$work/data.npz" --out "$work/$name" --rep rpmjr --objective x0 --preset "$preset" \
        --steps "$steps" --seed 0 --device "$dev" --checkpoint-every 0 --no-progress --no-plot \
        --stats-json "$work/$name.stats.json" >&2
}
train main "$device"
if [ "$device" = cuda ]; then train reference cpu; else train reference cpu VMDM_NUM_THREADS=1; fi
t0=$(date +%s.%N)
"$vmdm" sample --model "$work/main/checkpoint.pt" --num "$samples" --device "$device" --out "$work/samples.npz" --no-progress >&2
t1=$(date +%s.%N)
nccl=null
if [ "$gpus" -ge 2 ]; then
    port=$((29500 + RANDOM % 1000))
    for rank in 0 1; do
        RANK=$rank LOCAL_RANK=$rank WORLD_SIZE=2 LOCAL_WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 MASTER_PORT=$port \
            "$vmdm" train --data "$work/data.npz" --out "$work/nccl" --rep rpmjr --objective x0 --preset "$preset" \
            --steps "$steps" --seed 0 --device cuda --distributed --dist-backend nccl --checkpoint-every 0 --no-progress \
            --no-plot --stats-json "$work/nccl$rank.stats.json" >&2 &
    done
    wait
    nccl=$work/nccl0.stats.json
fi
refused=null
if [ "$device" = cpu ]; then
    # The error a user without a GPU gets: named, not a crash.
    if msg=$("$vmdm" sample --model "$work/main/checkpoint.pt" --num 1 --device cuda --out "$work/x.npz" 2>&1); then
        refused=false
    else
        case "$msg" in *"--device cuda"*) refused=true ;; *) refused=false ;; esac
    fi
fi
/usr/bin/python3 - "$work" "$device" "$gpus" "$preset" "$steps" "$samples" "$tolerance" "$t0" "$t1" "$nccl" "$refused" \
    "${out:-}" <<'EOF'
import json, pathlib, sys
work, device, gpus, preset, steps, samples, tol, t0, t1, nccl, refused, out = sys.argv[1:]
work = pathlib.Path(work)

def curve(name):
    rows = [json.loads(x) for x in (work / name / "log.jsonl").read_text().splitlines() if x.strip()]
    tail = rows[len(rows) // 2:]
    return sum(r["total"] for r in tail) / len(tail)

main, ref = curve("main"), curve("reference")
rel = abs(main - ref) / abs(ref)
result = {
    "device": device, "gpus": int(gpus), "preset": preset, "steps": int(steps),
    "steps_per_s": json.loads((work / "main.stats.json").read_text())["steps_per_second"],
    "reference_device": "cpu" if device == "cuda" else "cpu, 1 thread",
    "reference_steps_per_s": json.loads((work / "reference.stats.json").read_text())["steps_per_second"],
    "samples": int(samples), "samples_per_s_whole_process": int(samples) / (float(t1) - float(t0)),
    "loss_last_half": main, "reference_loss_last_half": ref, "loss_relative_difference": rel,
    "loss_agrees": rel <= float(tol), "tolerance": float(tol),
    "nccl_2_ranks": None if nccl == "null" else json.loads(pathlib.Path(nccl).read_text()),
    "cuda_refused_by_name": None if refused == "null" else refused == "true",
}
text = json.dumps(result, indent=1)
if out:
    pathlib.Path(out).write_text(text + "\n")
print(text)
sys.exit(0 if result["loss_agrees"] and result["cuda_refused_by_name"] is not False else 1)
EOF
