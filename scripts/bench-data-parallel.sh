#!/usr/bin/env bash
# Data-parallel training throughput on this machine's CPU: stage-1 training (ResNet-18, fused,
# 640x192, the default network) on a synthetic 1242x375 drive, run alone (world size 1) and as
# two ranks under torchrun (world size 2, gloo over loopback), interleaved ROUNDS times.
# Prints samples/s, the mean step split (comm = BatchNorm buffers + gradient all-reduce + loss
# mean) and the bytes each rank sends per step, with the load average.
#
#   bash scripts/bench-data-parallel.sh            # BATCH=2 STEPS=6 ROUNDS=2 FRAMES=40
#   THREADS=2 bash scripts/bench-data-parallel.sh  # libtorch threads of the one-rank run
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

BATCH="${BATCH:-2}"
STEPS="${STEPS:-6}"
ROUNDS="${ROUNDS:-2}"
FRAMES="${FRAMES:-40}"
cores="$(nproc)"
THREADS="${THREADS:-$cores}"
# Two ranks share the cores.
RANK_THREADS="${RANK_THREADS:-$(( THREADS / 2 > 0 ? THREADS / 2 : 1 ))}"

bash scripts/setup-torch.sh >/dev/null
cargo build --release -p fusiondepth --quiet
bin="$PWD/target/release/fusiondepth"
torchrun="$PWD/.venv-torch/bin/torchrun"

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$bin" synth --out "$work/data" --frames "$FRAMES" --seed 5 >/dev/null
split="$work/data/splits/synth/train_files.txt"

load() { cut -d' ' -f1-3 /proc/loadavg; }

# One run; prints its summary line.
run() {
    local world="$1" threads="$2" out="$work/run-$1-$RANDOM"
    local args=(train --data "$work/data" --split "$split" --out "$out" --batch-size "$BATCH"
        --max-steps "$STEPS" --threads "$threads" --workers 1 --checkpoint-every 0
        --keep-checkpoints 1)
    if [ "$world" = 1 ]; then
        FUSIONDEPTH_LOG=error "$bin" "${args[@]}" 2>/dev/null | grep '^trained'
    else
        FUSIONDEPTH_LOG=error GLOO_SOCKET_IFNAME=lo "$torchrun" --no-python \
            --nproc-per-node "$world" --master-addr 127.0.0.1 --master-port $(( 29000 + RANDOM % 2000 )) \
            "$bin" "${args[@]}" 2>/dev/null | grep '^trained'
    fi
}

echo "== data-parallel stage-1 training, $(lscpu | sed -n 's/^Model name:[[:space:]]*//p' | head -n1), $cores cores"
echo "   batch $BATCH per rank, $STEPS steps per run, one-rank threads $THREADS, per-rank threads $RANK_THREADS, $(date -u +%F)"
for round in $(seq "$ROUNDS"); do
    echo "round $round, load average $(load)"
    echo "  world 1: $(run 1 "$THREADS")"
    echo "  world 2: $(run 2 "$RANK_THREADS")"
done
echo "load average at the end $(load)"
