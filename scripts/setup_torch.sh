#!/bin/sh
# Makes .cache/venv-torch: a virtual environment over Debian's /usr/bin/python3 holding PyPI's `torch`
# wheel, whose package carries a whole LibTorch (headers, share/cmake/Torch, the CUDA build; it runs
# on the CPU too). Prints the Torch_DIR to give CMake:
#     cmake -S . -B build-torch2 -DTorch_DIR="$(sh scripts/setup_torch.sh)"
# Idempotent; the wheels are kept in .cache/wheels-torch so a venv made again needs no network.
# With it, the four nvidia-* wheels the CUDA torch cannot link or load without (below).
# TORCH_VERSION pins the version (default: the newest on PyPI when first made). Only its own wheel
# is installed (--no-deps): the CUDA libraries it loads come from the nvidia-* wheels, installed too
# when NVIDIA_WHEELS=1 (on a machine with a GPU; ~3 GB), not needed to compile and link.
set -eu
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.cache/venv-torch"
wheels="$root/.cache/wheels-torch"
spec="torch${TORCH_VERSION:+==$TORCH_VERSION}"
if [ ! -f "$venv/.installed" ]; then
    mkdir -p "$wheels"
    log="$root/.cache/setup-torch.log"
    if ! ls "$wheels"/torch-"${TORCH_VERSION:-}"*.whl >/dev/null 2>&1; then
        /usr/bin/python3 -m pip --disable-pip-version-check download --no-deps --dest "$wheels" "$spec" >"$log" 2>&1 ||
            { tail -3 "$log" >&2; exit 1; }
    fi
    rm -rf "$venv"
    { /usr/bin/python3 -m venv --system-site-packages "$venv" &&
        "$venv/bin/python" -m pip --disable-pip-version-check install --ignore-installed --no-deps --no-index --find-links "$wheels" \
            --no-warn-script-location "$spec"; } >"$log" 2>&1 || { tail -3 "$log" >&2; rm -rf "$venv"; exit 1; }
    touch "$venv/.installed"
fi
# What the CUDA torch needs to link and load at all, beyond the CUDA toolkit's own libraries
# (/usr/local/cuda): its NCCL, NVSHMEM, cuSPARSELt and cuFile wheels (~660 MB), at the versions
# its metadata pins.
if [ ! -f "$venv/.link-wheels" ]; then
    link_specs=$("$venv/bin/python" - <<'PY'
import importlib.metadata as md
want = ("nvidia-nccl", "nvidia-nvshmem", "nvidia-cusparselt")
reqs = [r.split(";")[0].strip() for r in md.requires("torch") or []]
print(" ".join([r for r in reqs if r.startswith(want)] + ["nvidia-cufile"]))
PY
)
    log="$root/.cache/setup-torch.log"
    { /usr/bin/python3 -m pip --disable-pip-version-check download --no-deps --dest "$wheels" $link_specs &&
        "$venv/bin/python" -m pip --disable-pip-version-check install --no-deps --no-index --find-links "$wheels" \
            --no-warn-script-location $link_specs; } >"$log" 2>&1 || { tail -3 "$log" >&2; exit 1; }
    touch "$venv/.link-wheels"
fi
if [ "${NVIDIA_WHEELS:-0}" = 1 ] && [ ! -f "$venv/.nvidia" ]; then
    "$venv/bin/python" -m pip --disable-pip-version-check install --ignore-installed --no-warn-script-location "$spec" >&2 && touch "$venv/.nvidia"
fi
# Found without importing torch (its Python side wants newer packages than Debian's; CMake needs none).
"$venv/bin/python" -c "import importlib.util, os; s = importlib.util.find_spec('torch'); \
print(os.path.join(os.path.dirname(s.origin), 'share', 'cmake', 'Torch'))" 2>/dev/null ||
    { echo "setup_torch: $venv has no usable torch" >&2; exit 1; }
