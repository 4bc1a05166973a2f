#!/usr/bin/env bash
# Map the recordings of a manifest as a Slurm job array, one shard per array task:
#
#   sbatch --array=0-7 examples/batch/slurm_map_array.sh scans.txt /shared/maps
#
# Each task maps the manifest entries whose position modulo the array size is its index
# (`sdfest map --manifest --shard I/N`), so the tasks together map every recording once. A rerun (e.g.
# after a node failure) skips the run folders that are complete for the same input and settings. Each
# task writes OUT/batch_shard_I_of_N.{json,md}; when all are done, `sdfest map --manifest scans.txt --out
# OUT` (everything skipped) writes the combined OUT/batch.md.
#SBATCH --job-name=sdfest-map
#SBATCH --cpus-per-task=2
#SBATCH --mem=8G
#SBATCH --time=02:00:00
set -euo pipefail
manifest="${1:?usage: slurm_map_array.sh MANIFEST OUT}"
out="${2:?usage: slurm_map_array.sh MANIFEST OUT}"
: "${SLURM_ARRAY_TASK_ID:?run this with sbatch --array}"
# Shard index and count from the array's range and step (--array=MIN-MAX[:STEP]), so that a stepped array
# still covers every shard: task IDs MIN, MIN+STEP, ..., MAX are shards 0, 1, ..., N-1.
min="${SLURM_ARRAY_TASK_MIN:-0}"
step="${SLURM_ARRAY_TASK_STEP:-1}"
: "${SLURM_ARRAY_TASK_MAX:?SLURM_ARRAY_TASK_MAX is not set}"
count=$(( (SLURM_ARRAY_TASK_MAX - min) / step + 1 ))
index=$(( (SLURM_ARRAY_TASK_ID - min) / step ))
exec "${SDFEST:-sdfest}" map --manifest "$manifest" --out "$out" --shard "$index/$count" "${@:3}"
