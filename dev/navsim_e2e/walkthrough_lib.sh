# Sourced by run_walkthrough.sh (NAVSIM v1.1) and run_walkthrough_v2.sh (NAVSIM v2.2) after they set
# NAVSIM_DEVKIT_ROOT, NUPLAN_DEVKIT_ROOT, VENV, E2E_ROOT, TITLE (the summary's heading) and PRINTED (the grep -o
# pattern of what a step's summary line shows): NAVSIM's environment variables, the logs folder, the summary's
# header ($E2E_ROOT/walkthrough.md), step() and finish().
export NAVSIM_DEVKIT_ROOT
export OPENSCENE_DATA_ROOT="$E2E_ROOT/data"
export NUPLAN_MAPS_ROOT="$E2E_ROOT/data/maps"
export NUPLAN_MAP_VERSION=nuplan-maps-v1.0
export NAVSIM_EXP_ROOT="$E2E_ROOT/exp"
export PYTHONPATH="$NAVSIM_DEVKIT_ROOT:$NUPLAN_DEVKIT_ROOT"
export PATH="$VENV/bin:$PATH"
export HYDRA_FULL_ERROR=1

LOGS="$E2E_ROOT/logs"
SUMMARY="$E2E_ROOT/walkthrough.md"
rm -rf "$NAVSIM_EXP_ROOT" "$LOGS"
mkdir -p "$NAVSIM_EXP_ROOT" "$LOGS"
FAILED=0
VERSIONS=$(python - <<'PY'
import platform, os, torch, pytorch_lightning, hydra, ray, setuptools
print(f"Python {platform.python_version()}, torch {torch.__version__}, pytorch-lightning {pytorch_lightning.__version__}, "
      f"hydra-core {hydra.__version__}, ray {ray.__version__}, setuptools {setuptools.__version__}, {os.cpu_count()} cores")
PY
)
{
    echo "# $TITLE"
    echo
    echo "$(date -u +%Y-%m-%dT%H:%M:%SZ), $VERSIONS"
    echo
    echo "| step | exit | wall [s] | printed |"
    echo "| --- | --- | --- | --- |"
} > "$SUMMARY"

step() {  # step NAME 'COMMAND' (evaluated by bash, so the quoting is the docs')
    local name="$1" cmd="$2" t0 rc wall printed
    echo "== $name: $cmd" | tee -a "$LOGS/commands.txt"
    t0=$(date +%s.%N)
    (cd "$E2E_ROOT" && eval "$cmd") > "$LOGS/$name.log" 2>&1
    rc=$?
    wall=$(python -c "print(f'{$(date +%s.%N) - $t0:.0f}')")
    printed=$(grep -ho "$PRINTED" "$LOGS/$name.log" | sed "s|$E2E_ROOT|\$E2E_ROOT|g" | awk '!seen[$0]++' | paste -sd ';' -)
    echo "   exit $rc, ${wall} s: $printed"
    echo "| $name | $rc | $wall | ${printed//|/\\|} |" >> "$SUMMARY"
    [ "$rc" = 0 ] || FAILED=1
    return $rc
}

finish() {  # finish [NOTE]: the checkpoints, stage 2's composed config and NOTE under the table; print; exit
    {
        echo
        echo "Checkpoints: stage 1 \`${CK1#$E2E_ROOT/}\`, stage 2 \`${CK2#$E2E_ROOT/}\` (under \$E2E_ROOT)."
        echo "Stage 2's composed config: $(grep -h "init_checkpoint_path\|^  loss" "$NAVSIM_EXP_ROOT"/drivedpo_stage2_dpo/*/code/hydra/config.yaml 2>/dev/null | sed 's/^ *//' | sed "s|$E2E_ROOT|\$E2E_ROOT|g" | paste -sd ';' -)"
        [ -z "${1:-}" ] || echo "$1"
        echo
        echo "The commands as run (checkpoint paths expanded): logs/commands.txt; each step's output: logs/<step>.log."
    } >> "$SUMMARY"
    cat "$SUMMARY"
    exit $FAILED
}
