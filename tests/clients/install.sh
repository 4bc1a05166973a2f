#!/usr/bin/env bash
# Installs the third-party clients that tests/clients/run.sh drives, at pinned versions, outside the repo
# so CI can cache them:
#   Python venv : $SDFEST_CLIENTS_VENV  (default $HOME/.cache/sdfest-clients/venv)
#   npm prefix  : $SDFEST_CLIENTS_NODE  (default $HOME/.cache/sdfest-clients/node)
# Re-running is cheap: a venv/prefix whose stamp matches the pinned lists is left as it is.
# Needs Python >= 3.11 (mujoco 4.x requires it; pybullet 3.2.7 ships a cp311 manylinux wheel, so nothing
# is compiled) and Node >= 18 with npm.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cache="${SDFEST_CLIENTS_HOME:-$HOME/.cache/sdfest-clients}"
venv="${SDFEST_CLIENTS_VENV:-$cache/venv}"
node_dir="${SDFEST_CLIENTS_NODE:-$cache/node}"
python="${PYTHON:-python3}"

# Exact versions verified to install on Python 3.11.7 / Node 20 (x86_64 manylinux wheels only).
GLTF_VALIDATOR_VERSION="2.0.0-dev.3.10"

t0=$(date +%s)
req="$here/requirements.txt"
stamp_py="$(sha256sum "$req" | cut -c1-16)"
if [ -x "$venv/bin/python" ] && [ "$(cat "$venv/.sdfest-stamp" 2>/dev/null)" = "$stamp_py" ]; then
  echo "python clients: up to date in $venv"
else
  echo "python clients: installing into $venv"
  rm -rf "$venv"
  "$python" -m venv "$venv"
  # --only-binary: fail fast instead of silently compiling (a source build of pybullet takes far longer).
  "$venv/bin/python" -m pip install --disable-pip-version-check --only-binary :all: -r "$req"
  echo "$stamp_py" > "$venv/.sdfest-stamp"
fi
t1=$(date +%s)

stamp_js="gltf-validator@$GLTF_VALIDATOR_VERSION"
if [ -f "$node_dir/node_modules/gltf-validator/package.json" ] \
   && [ "$(cat "$node_dir/.sdfest-stamp" 2>/dev/null)" = "$stamp_js" ]; then
  echo "node clients: up to date in $node_dir"
else
  echo "node clients: installing into $node_dir"
  rm -rf "$node_dir"
  mkdir -p "$node_dir"
  npm install --prefix "$node_dir" --no-audit --no-fund --save-exact "$stamp_js"
  echo "$stamp_js" > "$node_dir/.sdfest-stamp"
fi
t2=$(date +%s)

"$venv/bin/python" - <<'PY'
import importlib.metadata as md
for name in ("numpy", "trimesh", "pybullet", "mujoco", "mujoco-core", "mcap", "foxglove-schemas-protobuf"):
    try:
        print(f"  {name}=={md.version(name)}")
    except md.PackageNotFoundError:
        print(f"  {name}: not installed")
PY
echo "  gltf-validator@$(node -p "require('$node_dir/node_modules/gltf-validator/package.json').version")"
echo "install times: python $((t1 - t0)) s, node $((t2 - t1)) s"
