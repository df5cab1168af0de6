#!/usr/bin/env bash
# Installs YADE 2023.02a and the lab's dependencies from Debian's packages (idempotent, as root).
set -euo pipefail
pkgs="yade python3-numpy python3-scipy python3-matplotlib python3-h5py python3-yaml python3-pytest python3-hypothesis python3-dask python3-distributed python3-pandas python3-pip"
missing=""
for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends $missing
fi
# pure-Python packages Debian does not ship (SALib): pinned wheels into .deps, never their dependencies
cd "$(dirname "$0")/.."
if ! /usr/bin/python3 -c "import sys; sys.path.append('.deps'); import SALib; assert SALib.__version__ == '1.4.7'" 2>/dev/null; then
  rm -rf .deps
  /usr/bin/python3 -m pip install -q --no-deps --root-user-action=ignore --target .deps -r .ci/requirements-deps.txt
fi
/usr/bin/python3 - <<'PY'
import sys
sys.path.insert(0, "/usr/lib/x86_64-linux-gnu/yade-double/py")
import numpy, scipy, h5py, matplotlib, yaml
import dask, distributed  # the opt-in Dask executor (docs/dask.md)
import yade.config
sys.path.insert(0, ".")
from yade_lab.thirdparty import salib
salib()
print(f"setup ok: YADE {yade.config.version}, numpy {numpy.__version__} ({numpy.__file__}), dask {dask.__version__}")
assert numpy.__file__.startswith("/usr/lib/python3/"), "a second numpy shadows Debian's: YADE needs Debian's numpy"
PY
