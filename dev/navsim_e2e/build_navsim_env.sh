#!/usr/bin/env bash
# Builds NAVSIM v1.1's official environment (Python 3.9, torch 2.0.1, numpy 1.23.4, NAVSIM v1.1's requirements,
# nuplan-devkit and NAVSIM installed from local checkouts) from the package index, installs this checkout into it,
# and runs the test suite there twice: with NAVSIM installed only (the suite's stand-ins, DRIVEDPO_NO_NAVSIM unset)
# and with DRIVEDPO_NAVSIM_ROOT / DRIVEDPO_NUPLAN_ROOT set (the real NAVSIM classes, the `navsim`-marked tests).
#
# Inputs (environment variables; `make test-navsim-env` passes them):
#   NAVSIM_SRC   a NAVSIM v1.1 checkout (the folder with setup.py, requirements.txt and navsim/)      required
#   NUPLAN_SRC   a nuplan-devkit checkout (tag nuplan-devkit-v1.2; the folder with setup.py and nuplan/) required
#   PYTHON39     a Python 3.9 interpreter                                                       default: python3.9
#   NAVSIM_ENV   where the virtual environment goes (outside the checkout)       default: $TMPDIR/navsim-v1.1-py39
#   PYTEST_ARGS  extra pytest arguments                                                         default: none
#   SKIP_BUILD=1 reuse an environment built before (only the test runs); BUILD_ONLY=1 build, run no test
#
# NAVSIM v1.1's install needs three workarounds, all made here (docs/navsim.md, "Installing NAVSIM v1.1"):
#   1. its requirements.txt names nuplan-devkit by a git URL: that line is dropped, nuplan-devkit is installed from
#      NUPLAN_SRC instead (its setup.py lists no requirements; NAVSIM's requirements.txt carries them);
#   2. `pip install -e .` of NAVSIM reads that same requirements file and would clone nuplan-devkit: NAVSIM is
#      installed with --no-deps after its requirements;
#   3. pip's resolver backtracks for more than 12 minutes over boto3 / botocore releases unless urllib3<1.27 is
#      given: docs/navsim_v1.1_py39_constraints.txt carries it and NAVSIM's own pins.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
: "${NAVSIM_SRC:?set NAVSIM_SRC to a NAVSIM v1.1 checkout (the folder with setup.py and navsim/)}"
: "${NUPLAN_SRC:?set NUPLAN_SRC to a nuplan-devkit checkout (the folder with setup.py and nuplan/)}"
PYTHON39="${PYTHON39:-python3.9}"
NAVSIM_ENV="${NAVSIM_ENV:-${TMPDIR:-/tmp}/navsim-v1.1-py39}"
CONSTRAINTS="$ROOT/docs/navsim_v1.1_py39_constraints.txt"
NAVSIM_SRC="$(cd "$NAVSIM_SRC" && pwd)"
NUPLAN_SRC="$(cd "$NUPLAN_SRC" && pwd)"

for f in "$NAVSIM_SRC/setup.py" "$NAVSIM_SRC/requirements.txt" "$NAVSIM_SRC/navsim/__init__.py"; do
    test -f "$f" || { echo "NAVSIM_SRC=$NAVSIM_SRC: missing $f (not a NAVSIM v1.1 checkout)" >&2; exit 2; }
done
for f in "$NUPLAN_SRC/setup.py" "$NUPLAN_SRC/nuplan/__init__.py"; do
    test -f "$f" || { echo "NUPLAN_SRC=$NUPLAN_SRC: missing $f (not a nuplan-devkit checkout)" >&2; exit 2; }
done
case "$NAVSIM_ENV" in "$ROOT"|"$ROOT"/*) echo "NAVSIM_ENV=$NAVSIM_ENV: put it outside the checkout" >&2; exit 2 ;; esac

PY="$NAVSIM_ENV/bin/python"
if [ "${SKIP_BUILD:-0}" != 1 ]; then
    start=$(date +%s)
    "$PYTHON39" -c 'import sys; assert sys.version_info[:2] == (3, 9), sys.version' \
        || { echo "PYTHON39=$PYTHON39 is not Python 3.9" >&2; exit 2; }
    rm -rf "$NAVSIM_ENV"
    "$PYTHON39" -m venv "$NAVSIM_ENV"
    "$PY" -m pip install -q "pip==23.3.1"  # NAVSIM's environment.yml
    reqs="$NAVSIM_ENV/navsim-requirements.txt"
    grep -v -i '^[[:space:]]*nuplan-devkit' "$NAVSIM_SRC/requirements.txt" >"$reqs"  # workaround 1
    "$PY" -m pip install -c "$CONSTRAINTS" -r "$reqs"
    "$PY" -m pip install --no-deps -e "$NUPLAN_SRC"
    "$PY" -m pip install --no-deps -e "$NAVSIM_SRC"  # workaround 2
    "$PY" -m pip install -c "$CONSTRAINTS" -e "$ROOT[test,viz,fast,ray]"
    "$PY" -m pip check || true  # report only: NAVSIM's own pins leave a few declared conflicts
    echo "navsim-env: built $NAVSIM_ENV in $(($(date +%s) - start)) s"
fi
"$PY" - <<'EOF'
import navsim, nuplan, numpy, torch, pytorch_lightning, hydra, sys
print("navsim-env: python", sys.version.split()[0], "torch", torch.__version__, "numpy", numpy.__version__,
      "pytorch-lightning", pytorch_lightning.__version__, "hydra-core", hydra.__version__)
EOF
[ "${BUILD_ONLY:-0}" = 1 ] && exit 0

cd "$ROOT"
rc=0
echo "navsim-env: suite with NAVSIM installed (stand-ins)"
start=$(date +%s)
env -u DRIVEDPO_NAVSIM_ROOT -u DRIVEDPO_NUPLAN_ROOT -u DRIVEDPO_NO_NAVSIM \
    "$PY" -m pytest tests -p no:cacheprovider ${PYTEST_ARGS:-} || rc=1
echo "navsim-env: suite with NAVSIM installed: $(($(date +%s) - start)) s"
echo "navsim-env: suite with DRIVEDPO_NAVSIM_ROOT / DRIVEDPO_NUPLAN_ROOT (the real NAVSIM classes)"
start=$(date +%s)
env -u DRIVEDPO_NO_NAVSIM DRIVEDPO_NAVSIM_ROOT="$NAVSIM_SRC" DRIVEDPO_NUPLAN_ROOT="$NUPLAN_SRC" \
    "$PY" -m pytest tests -p no:cacheprovider ${PYTEST_ARGS:-} || rc=1
echo "navsim-env: suite with the NAVSIM roots: $(($(date +%s) - start)) s"
exit $rc
