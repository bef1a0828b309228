#!/usr/bin/env bash
# Checks a fusiondepth binary built without libtorch (`--no-default-features`): it links no
# libtorch, runs the file-based pipeline end to end (synth → export-gt → gdc → eval on files), and
# refuses the network subcommands with a clear message.
# Usage: scripts/lite-smoke.sh path/to/fusiondepth
set -euo pipefail
bin="$1"
if ldd "$bin" 2>/dev/null | grep -q torch; then
  echo "lite-smoke: $bin links libtorch"; exit 1
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$bin" synth --out "$work/kitti" --frames 8 --width 416 --height 128 > /dev/null
split="$work/kitti/splits/synth/test_files.txt"
"$bin" export-gt --data "$work/kitti" --split "$split" --format npy --out "$work/gt" > /dev/null
# GT 25 % too far is the prediction; GDC must bring it back towards the LiDAR.
"$bin" gdc --data "$work/kitti" --split "$split" --pred "$work/gt" --pred-scale 1.25 --out "$work/gdc" \
  | tee "$work/gdc.log"
grep -q "frames corrected" "$work/gdc.log"
"$bin" eval --gt "$work/gt" --pred "$work/gdc" > "$work/eval.log"
grep -qi "abs" "$work/eval.log" || { cat "$work/eval.log"; exit 1; }
if "$bin" infer --model none --data "$work/kitti" --split "$split" --out "$work/x" 2> "$work/err.log"; then
  echo "lite-smoke: infer ran in a torch-free build"; exit 1
fi
grep -q "built without libtorch" "$work/err.log" || { echo "lite-smoke: infer did not say why:"; cat "$work/err.log"; exit 1; }
if "$bin" gdc --data "$work/kitti" --split "$split" --pred "$work/gt" --out "$work/y" --gdc-device cpu \
  2> "$work/err.log"; then
  echo "lite-smoke: gdc --gdc-device ran in a torch-free build"; exit 1
fi
grep -q "built without" "$work/err.log" || { echo "lite-smoke: gdc --gdc-device did not say why:"; cat "$work/err.log"; exit 1; }
echo "lite-smoke: ok ($(grep -c . "$work/eval.log") lines of eval output)"
