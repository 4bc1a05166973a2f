#!/usr/bin/env bash
# Runs the real-client checks on an export folder; installs nothing (see install.sh).
#   tests/clients/run.sh OUT
# Uses the venv at $SDFEST_CLIENTS_VENV and the npm prefix at $SDFEST_CLIENTS_NODE (defaults under
# ${SDFEST_CLIENTS_HOME:-$HOME/.cache/sdfest-clients}). Runs all five checks even when one fails, then
# prints a summary line; exit status 0 only when all five pass.
set -uo pipefail
if [ $# -ne 1 ]; then
  echo "usage: $0 OUT" >&2
  exit 2
fi
out="$1"
here="$(cd "$(dirname "$0")" && pwd)"
cache="${SDFEST_CLIENTS_HOME:-$HOME/.cache/sdfest-clients}"
venv="${SDFEST_CLIENTS_VENV:-$cache/venv}"
export SDFEST_CLIENTS_NODE="${SDFEST_CLIENTS_NODE:-$cache/node}"
py="$venv/bin/python"
if [ ! -x "$py" ] || [ ! -d "$SDFEST_CLIENTS_NODE/node_modules/gltf-validator" ]; then
  echo "run.sh: clients not installed ($venv, $SDFEST_CLIENTS_NODE); run tests/clients/install.sh" >&2
  exit 2
fi
if [ ! -d "$out" ]; then
  echo "run.sh: $out is not a folder" >&2
  exit 2
fi

passed=0
failed=0
failed_names=()
check() {
  local name="$1"
  shift
  echo "=== $name"
  if "$@"; then
    passed=$((passed + 1))
  else
    failed=$((failed + 1))
    failed_names+=("$name")
  fi
}
check gltf-validator node "$here/validate_gltf.mjs" "$out"
check trimesh "$py" "$here/check_trimesh.py" "$out"
check pybullet "$py" "$here/drop_pybullet.py" "$out"
check mujoco "$py" "$here/drop_mujoco.py" "$out"
check foxglove "$py" "$here/check_foxglove.py" "$out"
if [ "$failed" -gt 0 ]; then
  echo "failed: ${failed_names[*]}"
fi
echo "clients: $passed passed, $failed failed"
[ "$failed" -eq 0 ]
