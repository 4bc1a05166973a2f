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
# The array's size: SLURM_ARRAY_TASK_COUNT where the Slurm version sets it, else max - min + 1.
count="${SLURM_ARRAY_TASK_COUNT:-$(( SLURM_ARRAY_TASK_MAX - SLURM_ARRAY_TASK_MIN + 1 ))}"
index=$(( SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0} ))
exec "${SDFEST:-sdfest}" map --manifest "$manifest" --out "$out" --shard "$index/$count" "${@:3}"
