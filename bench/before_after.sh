#!/bin/sh
# Times the same user-facing commands with two builds of vMDM (e.g. the last release and this
# tree), one after the other, on models/default.pt: wall and CPU seconds of whole processes.
#   sh bench/before_after.sh OLD_BUILD_DIR NEW_BUILD_DIR [DATA.npz]
# DATA.npz (from `vmdm prepare`) adds 30 training steps of the paper preset.
set -eu
old=$1 new=$2 data=${3:-}
root=$(cd "$(dirname "$0")/.." && pwd)
model=$root/models/default.pt
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
t() {  # label, build, command...
    label=$1 build=$2
    shift 2
    /usr/bin/time -f "%e %U %S %M" -o "$tmp/time" "$build/bin/vmdm" "$@" >/dev/null 2>&1
    read -r wall user sys rss <"$tmp/time"
    printf '{"case": "%s", "build": "%s", "wall_s": %s, "user_s": %s, "system_s": %s, "max_rss_mib": %s}\n' \
        "$label" "$build" "$wall" "$user" "$sys" "$((rss / 1024))"
}
for b in "$old" "$new"; do
    t "sample num 1 ddim 50 (CLI)" "$b" sample --model "$model" --out "$tmp/a.npz" --num 1 --steps 50 --no-progress
    t "sample num 64 ddim 50" "$b" sample --model "$model" --out "$tmp/b.npz" --num 64 --steps 50 --no-progress
    t "sample num 1000 ddim 4" "$b" sample --model "$model" --out "$tmp/c.npz" --num 1000 --steps 4 --no-progress
    if [ -n "$data" ]; then
        t "train paper preset rp6jr 30 steps" "$b" train --data "$data" --out "$tmp/run_$(basename "$b")" --rep rp6jr \
            --preset paper --steps 30 --checkpoint-every 0 --no-progress
    fi
done
