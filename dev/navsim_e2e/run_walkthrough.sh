#!/usr/bin/env bash
# docs/navsim.md's walk-through, run end to end on the tiny synthetic NAVSIM dataset of `drivedpo scenes export-navsim`:
# NAVSIM v1.1's own scripts as docs/navsim.md writes them (only the split names, the paths and, on a machine
# without a GPU, the trainer's accelerator / epochs differ), plus `drivedpo cache build` / `cache verify`.
# Each step's command, exit code, wall time and printed PDMS go to $E2E_ROOT/walkthrough.md, its output to
# $E2E_ROOT/logs/. Usage (see README.md beside this file):
#   NAVSIM_DEVKIT_ROOT=$REF/navsim NUPLAN_DEVKIT_ROOT=$REF/nuplan-devkit VENV=$REF/venv E2E_ROOT=$OUT \
#   VOCAB_SRC=$DATA/navtrain_vocab_8192.npy bash dev/navsim_e2e/run_walkthrough.sh
set -u
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
: "${NAVSIM_DEVKIT_ROOT:?a COPY of NAVSIM v1.1 (the folder holding navsim/)}"
: "${NUPLAN_DEVKIT_ROOT:?nuplan-devkit (the folder holding nuplan/)}"
: "${VENV:?the environment with the requirements of NAVSIM, the package and drivedpo}"
: "${E2E_ROOT:?a folder for the dataset, the outputs of NAVSIM and the logs (outside the checkout)}"
: "${VOCAB_SRC:?the 8192-anchor vocabulary navtrain_vocab_8192.npy (GTRS traj_final/8192.npy, see docs/navsim.md)}"
# on a machine without a GPU: NAVSIM's trainer defaults to accelerator=gpu (strategy ddp, precision 16-mixed ->
# Lightning uses bf16-mixed on the CPU); tiny epochs
TRAIN_EXTRA="${TRAIN_EXTRA:-trainer.params.max_epochs=1 trainer.params.accelerator=cpu}"

TITLE="NAVSIM v1.1 walk-through on the tiny synthetic dataset"
PRINTED='Final average score of valid results: [0-9.]*\|Completed dataset caching[^.]*\|cache build .*anchor-scenes/s\|cache verify .*: [A-Z]*\|Your submission filed was saved to [^ ]*\|Num training samples: [0-9]*\|train/loss_epoch=[0-9.]*\|Number of successful scenarios: [0-9]*\|wrote [0-9]* scenes[^,]*\|submission: keys.*\|parity: .*\|split_tokens: [0-9]* tokens of [^ ]*\|^OK: .*\|^INVALID: .*'
source "$HERE/walkthrough_lib.sh"

cp "$VOCAB_SRC" "$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy"
step 0_dataset "drivedpo scenes export-navsim --version v1.1 --out \$OPENSCENE_DATA_ROOT --navsim-root \$NAVSIM_DEVKIT_ROOT"

step 1_metric_cache_train 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_metric_caching.py train_test_split=e2e_tiny_trainval \
    cache.cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtrain'
step 1_metric_cache_test 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_metric_caching.py train_test_split=e2e_tiny_test \
    cache.cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest'

step 2_cache_build 'drivedpo cache build --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    --navsim-metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtrain --out $NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain'
step 2_cache_verify 'drivedpo cache verify $NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain'
# our cache against NAVSIM's own pdm_score, 64 anchors per scene (the map path: a real nuPlan map API)
step 2_cache_parity "python $HERE/check_parity.py --metric-cache \$NAVSIM_EXP_ROOT/metric_cache_navtrain \
    --pdms-cache \$NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain --anchors \$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy"

step 3_stage1 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=drivedpo_agent experiment_name=drivedpo_stage1 \
    train_test_split=e2e_tiny_trainval agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    agent.pdms_cache_path=$NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain '"$TRAIN_EXTRA"
CK1=$(ls -t "$NAVSIM_EXP_ROOT"/drivedpo_stage1/*/lightning_logs/version_0/checkpoints/*.ckpt 2>/dev/null | head -1)
echo "   stage-1 checkpoint: $CK1"

step 4_stage2_dpo 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=drivedpo_agent experiment_name=drivedpo_stage2_dpo \
    train_test_split=e2e_tiny_trainval agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    agent.pdms_cache_path=$NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain agent.loss=dpo \
    "agent.init_checkpoint_path='"'$CK1'"'" '"$TRAIN_EXTRA"
CK2=$(ls -t "$NAVSIM_EXP_ROOT"/drivedpo_stage2_dpo/*/lightning_logs/version_0/checkpoints/*.ckpt 2>/dev/null | head -1)
echo "   stage-2 checkpoint: $CK2"

step 5_pdm_score 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py agent=drivedpo_agent experiment_name=drivedpo_eval \
    train_test_split=e2e_tiny_test agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest \
    "agent.checkpoint_path='"'$CK2'"'"'
# the anchors' own 40 poses at 0.1 s instead of NAVSIM's 8 at 0.5 s (docs/navsim.md, step 5)
step 5_pdm_score_40_poses 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py agent=drivedpo_agent experiment_name=drivedpo_eval_40 \
    train_test_split=e2e_tiny_test agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest "agent.trajectory_sampling=null" \
    "agent.checkpoint_path='"'$CK2'"'"'
# the same scoring with NAVSIM's own human agent: a check of the dataset (map, logs, metric cache)
step 5_pdm_score_human_agent 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py agent=human_agent experiment_name=human_eval \
    train_test_split=e2e_tiny_test metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest'

step 6_submission 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission train_test_split=e2e_tiny_test \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
# the split's token list from NAVSIM's SceneLoader, and our check of the submission against it
step 6_split_tokens "python $HERE/split_tokens.py e2e_tiny_test --out \$NAVSIM_EXP_ROOT/e2e_tiny_test_tokens.txt"
SUB=$(ls -t "$NAVSIM_EXP_ROOT"/drivedpo_submission/*/submission.pkl 2>/dev/null | head -1)
step 6_submit_check "drivedpo submit --check $SUB --split-tokens \$NAVSIM_EXP_ROOT/e2e_tiny_test_tokens.txt"
# what the submission holds (a pickle this run's step 6 wrote)
step 6_submission_check 'python -c "
import glob, pickle, sys
path = sorted(glob.glob(sys.argv[1] + \"/drivedpo_submission/*/submission.pkl\"))[-1]
sub = pickle.load(open(path, \"rb\"))
pred = sub[\"predictions\"][0]
t = next(iter(pred.values()))
print(\"submission: keys\", sorted(sub), \"-\", len(pred), \"trajectories of\", t.poses.shape, \"poses at\", t.trajectory_sampling.interval_length, \"s\")
" $NAVSIM_EXP_ROOT'

finish
