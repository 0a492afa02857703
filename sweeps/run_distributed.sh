#!/usr/bin/env bash
# Split one sweep over N processes on this machine with jax.distributed (the cluster recipe in
# docs/sweeps.md runs the same command once per host). Each process computes the chunks
# i with i mod N == its id and writes them to OUT.parts/; process 0 waits for all chunks and
# writes OUT. Every process gets DEVICES CPU devices (default: cores / N).
#
#   sweeps/run_distributed.sh sweeps/mass_ratio.toml /tmp/mass_ratio.nc 2
set -euo pipefail
config=${1:?usage: run_distributed.sh CONFIG.toml OUT.nc [N_PROCESSES] [PORT]}
out=${2:?usage: run_distributed.sh CONFIG.toml OUT.nc [N_PROCESSES] [PORT]}
n=${3:-2}
port=${4:-12355}
devices=${DEVICES:-$(( $(nproc) / n > 0 ? $(nproc) / n : 1 ))}
msidm=${MSIDM:-msidm}
pids=()
for ((i = 1; i < n; i++)); do
  "$msidm" sweep "$config" --out "$out" --devices "$devices" --no-progress \
    --coordinator "localhost:$port" --num-processes "$n" --process-id "$i" &
  pids+=($!)
done
"$msidm" sweep "$config" --out "$out" --devices "$devices" \
  --coordinator "localhost:$port" --num-processes "$n" --process-id 0
for pid in "${pids[@]}"; do wait "$pid"; done
