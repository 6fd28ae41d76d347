#!/usr/bin/env bash
# Regenerate the fixture excitation bag test/data/bags/excitation_seed1 and its truth file
# test/data/excitation_truth_seed1.yaml: an in-process emulated session (deterministic, ~1 s;
# python -m arash_control.identification.excitation_bag --help for the options, e.g. another --seed).
# Usage: ros_ws/make_excitation_bag.sh [--seed N] [--out DIR]     (default 1, test/data)
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
seed=1
out="$repo/test/data"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --seed) seed="${2:?--seed needs a number}"; shift 2 ;;
    --out) out="${2:?--out needs a folder}"; shift 2 ;;
    -h|--help) sed -n '2,5p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "make_excitation_bag.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cd "$repo/ros_ws"   # not the repository root: it would shadow the installed packages
python -P -m arash_control.identification.excitation_bag --output "$tmp/excitation_seed$seed" --seed "$seed" \
    --truth-output "$tmp/excitation_truth_seed$seed.yaml"
mkdir -p "$out/bags"
rm -rf "$out/bags/excitation_seed$seed"
mv "$tmp/excitation_seed$seed" "$out/bags/"
mv "$tmp/excitation_truth_seed$seed.yaml" "$out/"
echo "fixture: $out/bags/excitation_seed$seed, truth $out/excitation_truth_seed$seed.yaml"
