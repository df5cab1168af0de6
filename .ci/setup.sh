#!/usr/bin/env bash
# Installs YADE 2023.02a and the lab's dependencies from Debian's packages (idempotent, as root).
set -euo pipefail
pkgs="yade python3-numpy python3-scipy python3-matplotlib python3-h5py python3-yaml python3-pytest python3-hypothesis python3-dask python3-distributed"
missing=""
for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends $missing
fi
/usr/bin/python3 - <<'PY'
import sys
sys.path.insert(0, "/usr/lib/x86_64-linux-gnu/yade-double/py")
import numpy, scipy, h5py, matplotlib, yaml
import dask, distributed  # the opt-in Dask executor (docs/dask.md)
import yade.config
print(f"setup ok: YADE {yade.config.version}, numpy {numpy.__version__} ({numpy.__file__}), dask {dask.__version__}")
assert numpy.__file__.startswith("/usr/lib/python3/"), "a second numpy shadows Debian's: YADE needs Debian's numpy"
PY
