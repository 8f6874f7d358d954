#!/usr/bin/env bash
# The NAVSIM v2.2 walk-through (docs/navsim_v2.md), run end to end on the tiny synthetic dataset of
# `drivedpo scenes export-navsim --version v2`: NAVSIM v2.2's own scripts (run_metric_caching.py, run_training.py stage 1 and
# stage 2, run_pdm_score_one_stage.py, run_create_submission_pickle.py), unchanged, plus `drivedpo cache build
# --metric-set v2` / `cache verify` / `submit --check` and two checks of our EPDMS against NAVSIM's (check_parity.py --navsim-version v2
# on sampled anchors, compare_csv_v2.py on the agent's own trajectories). Each step's command, exit code, wall time
# and printed numbers go to $E2E_ROOT/walkthrough.md, its output to $E2E_ROOT/logs/. Usage (README.md beside this):
#   NAVSIM_DEVKIT_ROOT=$E2E_V2/navsim NUPLAN_DEVKIT_ROOT=$REF/nuplan-devkit VENV=$REF/venv E2E_ROOT=$E2E_V2/run \
#   VOCAB_SRC=$DATA/navtrain_vocab_8192.npy bash dev/navsim_e2e/run_walkthrough_v2.sh
set -u
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
: "${NAVSIM_DEVKIT_ROOT:?a COPY of NAVSIM v2.2 (the folder holding navsim/; git archive tags/v2.2 navsim)}"
: "${NUPLAN_DEVKIT_ROOT:?nuplan-devkit (the folder holding nuplan/)}"
: "${VENV:?the environment with the requirements of NAVSIM, the package and drivedpo}"
: "${E2E_ROOT:?a folder for the dataset, the outputs of NAVSIM and the logs (outside the checkout)}"
: "${VOCAB_SRC:?the 8192-anchor vocabulary navtrain_vocab_8192.npy (GTRS traj_final/8192.npy, see docs/navsim.md)}"
# no GPU here: NAVSIM's trainer defaults to accelerator=gpu (strategy ddp, precision 16-mixed -> Lightning uses
# bf16-mixed on CPU); tiny epochs
TRAIN_EXTRA="${TRAIN_EXTRA:-trainer.params.max_epochs=1 trainer.params.accelerator=cpu}"
PARITY_SAMPLE="${PARITY_SAMPLE:-64}"

TITLE="NAVSIM v2.2 walk-through on the tiny synthetic dataset"
PRINTED='Final average score of valid results: [0-9.]*\|Completed dataset caching[^.]*\|cache build .*anchor-scenes/s\|cache verify .*: [A-Z]*\|Your submission filed was saved to [^ ]*\|Num training samples: [0-9]*\|train/loss_epoch=[0-9.]*\|Number of successful scenarios: [0-9]*\|Number of failed scenarios: [0-9]*\|wrote [0-9]* scenes[^,]*\|submission: keys.*\|parity v2: .*\|compare v2: .*\|average_all_frames: .*\|^OK: .*\|^FAIL.*\|TypeError: .*\|two-stage: .*\|Final extended pdm score of valid results: [0-9.]*\|wrote [0-9]* synthetic scenes [^;]*\|wrote [0-9]* original and [0-9]* synthetic scenes [^;]*\|generated [0-9]* scenes into [^ ]*\|compare two-stage: .*\|max |diff| per metric: .*\|^extended_pdm_score_[a-z_]*:\{0,1\} .*\|swap [a-z ]*: .*'
source "$HERE/walkthrough_lib.sh"

newest() { ls -t $1 2>/dev/null | head -1; }
# the CSV's average row (NAVSIM's columns), for the summary
csv_average() {
    python -c "
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
avg = rows[-1]
cols = ['no_at_fault_collisions', 'drivable_area_compliance', 'driving_direction_compliance', 'traffic_light_compliance',
        'ego_progress', 'time_to_collision_within_bound', 'lane_keeping', 'history_comfort', 'two_frame_extended_comfort', 'score']
names = ['NC', 'DAC', 'DDC', 'TLC', 'EP', 'TTC', 'LK', 'HC', 'EC', 'EPDMS']
print('average_all_frames:', ', '.join(f'{n} {float(avg[c]):.4f}' for n, c in zip(names, cols)), f'({len(rows) - 1} tokens)')
" "$1"
}

# the two-stage CSV's summary rows (NAVSIM v2.2 run_pdm_score.py)
csv_two_stage() {
    python -c "
import csv, sys
rows = {r['token']: r for r in csv.DictReader(open(sys.argv[1]))}
keys = ['extended_pdm_score_stage_one', 'extended_pdm_score_stage_two', 'extended_pdm_score_combined']
n1 = sum(len(t) == 16 for t in rows); n2 = sum(len(t) == 17 for t in rows)
print('two-stage:', ', '.join(f'{k} {float(rows[k][\"score\"]):.4f}' for k in keys), f'({n1} original, {n2} synthetic tokens)')
" "$1"
}

cp "$VOCAB_SRC" "$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy"
step 0_dataset "drivedpo scenes export-navsim --version v2 --out \$OPENSCENE_DATA_ROOT --navsim-root \$NAVSIM_DEVKIT_ROOT"

# v2.2: the cache folder is `metric_cache_path` (default_dataset_paths.yaml), v1.1's was `cache.cache_path`
step 1_metric_cache_train 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_metric_caching.py train_test_split=e2e_tiny_trainval \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtrain'
step 1_metric_cache_test 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_metric_caching.py train_test_split=e2e_tiny_test \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest'

step 2_cache_build 'drivedpo cache build --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    --navsim-metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtrain --metric-set v2 --out $NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain'
step 2_cache_verify 'drivedpo cache verify $NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain'
# our cache against NAVSIM v2.2's own pdm_score (one stage, human filter, log replay), sampled anchors per scene
step 2_cache_parity "python $HERE/check_parity.py --navsim-version v2 --metric-cache \$NAVSIM_EXP_ROOT/metric_cache_navtrain \
    --pdms-cache \$NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain --anchors \$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy --sample $PARITY_SAMPLE"
# the test split's cache too: for step 7 (our EPDMS of the agent's own trajectories)
step 2_cache_build_test 'drivedpo cache build --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    --navsim-metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtest --metric-set v2 --out $NAVSIM_EXP_ROOT/drivedpo_epdms_navtest'

step 3_stage1 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=drivedpo_agent experiment_name=drivedpo_stage1 \
    train_test_split=e2e_tiny_trainval agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    agent.pdms_cache_path=$NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain '"$TRAIN_EXTRA"
CK1=$(newest "$NAVSIM_EXP_ROOT/drivedpo_stage1/*/lightning_logs/version_0/checkpoints/*.ckpt")
echo "   stage-1 checkpoint: $CK1"

step 4_stage2_dpo 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=drivedpo_agent experiment_name=drivedpo_stage2_dpo \
    train_test_split=e2e_tiny_trainval agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    agent.pdms_cache_path=$NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain agent.loss=dpo \
    "agent.init_checkpoint_path='"'$CK1'"'" '"$TRAIN_EXTRA"
CK2=$(newest "$NAVSIM_EXP_ROOT/drivedpo_stage2_dpo/*/lightning_logs/version_0/checkpoints/*.ckpt")
echo "   stage-2 checkpoint: $CK2"

step 5_pdm_score_one_stage 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score_one_stage.py agent=drivedpo_agent \
    experiment_name=drivedpo_eval train_test_split=e2e_tiny_test agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest "agent.checkpoint_path='"'$CK2'"'"'
step 5_csv "csv_average $(newest "$NAVSIM_EXP_ROOT/drivedpo_eval/*/*.csv")"
# the anchors' own 40 poses at 0.1 s instead of 8 at 0.5 s: the trajectories the per-anchor cache scores (step 7)
step 5_pdm_score_one_stage_40_poses 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score_one_stage.py agent=drivedpo_agent \
    experiment_name=drivedpo_eval_40 train_test_split=e2e_tiny_test agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest "agent.trajectory_sampling=null" "agent.checkpoint_path='"'$CK2'"'"'
step 5_csv_40_poses "csv_average $(newest "$NAVSIM_EXP_ROOT/drivedpo_eval_40/*/*.csv")"
# NAVSIM's own human agent: a check of the dataset (map, logs, traffic lights, metric cache)
step 5_pdm_score_human_agent 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score_one_stage.py agent=human_agent \
    experiment_name=human_eval train_test_split=e2e_tiny_test metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_navtest'
step 5_csv_human_agent "csv_average $(newest "$NAVSIM_EXP_ROOT/human_eval/*/*.csv")"

step 6_submission 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission train_test_split=e2e_tiny_test \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
SUB=$(newest "$NAVSIM_EXP_ROOT/drivedpo_submission/*/submission.pkl")
# the split's tokens = the test metric cache's (<log>/unknown/<token>/)
ls "$NAVSIM_EXP_ROOT"/metric_cache_navtest/*/unknown | grep -v ":" | grep . | sort > "$NAVSIM_EXP_ROOT/e2e_tiny_test_tokens.txt"
step 6_submit_check "drivedpo submit --check $SUB --split-tokens \$NAVSIM_EXP_ROOT/e2e_tiny_test_tokens.txt"
step 6_submission_content 'python -c "
import pickle, sys
sub = pickle.load(open(sys.argv[1], \"rb\"))
first, second = sub[\"first_stage_predictions\"][0], sub[\"second_stage_predictions\"][0]
t = next(iter(first.values()))
print(\"submission: keys\", sorted(sub), \"-\", len(first), \"first-stage and\", len(second), \"second-stage trajectories of\", t.poses.shape, \"poses at\", t.trajectory_sampling.interval_length, \"s\")
" '"$SUB"
# NAVSIM v2.2 as shipped: its one-stage filters (navtest's here, its log / token lists cleared so that it reads the
# tiny logs) leave reactive_synthetic_initial_tokens null, and the script fails on the second stage (TypeError);
# expected exit 1, not counted as a failure of the walk-through. Then the same with the key added as [] (exit 0).
NAVTEST_FILTER='train_test_split/scene_filter=navtest train_test_split.scene_filter.log_names=null train_test_split.scene_filter.tokens=null'
FAILED_BEFORE=$FAILED
step 6_submission_navtest_filter 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission_navtest_filter train_test_split=e2e_tiny_test '"$NAVTEST_FILTER"' \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
if [ $? = 1 ] && grep -q "TypeError: 'NoneType' object is not iterable" "$LOGS/6_submission_navtest_filter.log"; then
    FAILED=$FAILED_BEFORE
else
    FAILED=1
fi
step 6_submission_navtest_filter_empty_stage_two 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission_navtest_filter_fixed train_test_split=e2e_tiny_test '"$NAVTEST_FILTER"' \
    "+train_test_split.scene_filter.reactive_synthetic_initial_tokens=[]" \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
step 6_submission_navtest_filter_content "python -c \"
import pickle, sys
sub = pickle.load(open(sys.argv[1], 'rb'))
print('submission: keys', sorted(sub), '-', len(sub['first_stage_predictions'][0]), 'first-stage and', len(sub['second_stage_predictions'][0]), 'second-stage trajectories')
\" $(newest "$NAVSIM_EXP_ROOT/drivedpo_submission_navtest_filter_fixed/*/submission.pkl")"

# step 7: NAVSIM's CSV of the agent's own trajectories (40 poses) against our per-anchor EPDMS of the same anchors
step 7_submission_40_poses 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission_40 train_test_split=e2e_tiny_test \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy "agent.trajectory_sampling=null" \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
step 7_compare_csv "python $HERE/compare_csv_v2.py --csv $(newest "$NAVSIM_EXP_ROOT/drivedpo_eval_40/*/*.csv") \
    --submission $(newest "$NAVSIM_EXP_ROOT/drivedpo_submission_40/*/submission.pkl") \
    --pdms-cache \$NAVSIM_EXP_ROOT/drivedpo_epdms_navtest --anchors \$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy"

# step 8 (two-stage): a tiny navhard-like split (make_two_stage_v2.py: perturbed synthetic copies of the test
# scenes, NAVSIM's default synthetic paths), NAVSIM v2.2's metric caching of it, its two-stage run_pdm_score.py
# (reactive IDM traffic in both stages), the human agent on it, and a two-stage submission
step 8_two_stage_scenes "python $HERE/make_two_stage_v2.py --data \$OPENSCENE_DATA_ROOT --navsim-root \$NAVSIM_DEVKIT_ROOT"
step 8_metric_cache_two_stage 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_metric_caching.py train_test_split=e2e_tiny_two_stage \
    metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_two_stage'
step 8_pdm_score_two_stage 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py agent=drivedpo_agent \
    experiment_name=drivedpo_eval_two_stage train_test_split=e2e_tiny_two_stage \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_two_stage \
    "agent.checkpoint_path='"'$CK2'"'"'
step 8_csv_two_stage "csv_two_stage $(newest "$NAVSIM_EXP_ROOT/drivedpo_eval_two_stage/*/*.csv")"
step 8_pdm_score_two_stage_human_agent 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py agent=human_agent \
    experiment_name=human_eval_two_stage train_test_split=e2e_tiny_two_stage metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_two_stage'
step 8_csv_two_stage_human_agent "csv_two_stage $(newest "$NAVSIM_EXP_ROOT/human_eval_two_stage/*/*.csv")"
step 8_submission_two_stage 'python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission_two_stage train_test_split=e2e_tiny_two_stage \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
# the split's tokens: stage one = the original (16-character) tokens of the two-stage metric cache, stage two = the
# synthetic (17-character) ones
ls "$NAVSIM_EXP_ROOT"/metric_cache_two_stage/*/unknown | grep -v ":" | grep . | awk 'length($0) == 16' | sort > "$NAVSIM_EXP_ROOT/two_stage_tokens_one.txt"
ls "$NAVSIM_EXP_ROOT"/metric_cache_two_stage/*/unknown | grep -v ":" | grep . | awk 'length($0) == 17' | sort > "$NAVSIM_EXP_ROOT/two_stage_tokens_two.txt"
step 8_submit_check_two_stage "drivedpo submit --check $(newest "$NAVSIM_EXP_ROOT/drivedpo_submission_two_stage/*/submission.pkl") \
    --split-tokens \$NAVSIM_EXP_ROOT/two_stage_tokens_one.txt --stage-two-tokens \$NAVSIM_EXP_ROOT/two_stage_tokens_two.txt"

# step 9 (two-stage on REALISTIC second-stage frames): a two-stage suite of our generator (`scenes generate
# --two-stage K`: previous frame at -0.5 s, K perturbed pairs at +4.0 / +3.5 s, sensors from the perturbed ego) made
# NAVSIM's data (make_two_stage_suite_v2.py: logs, synthetic scene pickles, GPKG map, split e2e_suite_two_stage) in its
# own OPENSCENE_DATA_ROOT ($E2E_ROOT/data_suite, maps there); NAVSIM's metric caching and two-stage run_pdm_score.py
# with its constant_velocity_agent against `drivedpo evaluate --agent constant_velocity --two-stage` on the same
# files (compare_two_stage_v2.py), then the same with NAVSIM's PDM-Closed references and centerlines swapped into
# the scene files (swap_reference_v2.py: exact); with SUITE_AGENT=1 also the DriveDPO agent, a two-stage submission
# and `submit --check`
SUITE="$E2E_ROOT/suite"
SUITE_ENV='OPENSCENE_DATA_ROOT=$E2E_ROOT/data_suite NUPLAN_MAPS_ROOT=$E2E_ROOT/data_suite/maps'
SUITE_N="${SUITE_N:-5}"
SUITE_K="${SUITE_K:-2}"
step 9_suite_generate "rm -rf $SUITE && drivedpo scenes generate --out $SUITE --n $SUITE_N --seed 0 --two-stage $SUITE_K --quiet"
step 9_suite_data "$SUITE_ENV python $HERE/make_two_stage_suite_v2.py --suite $SUITE --data \$E2E_ROOT/data_suite \
    --navsim-root \$NAVSIM_DEVKIT_ROOT"
step 9_metric_cache_suite "$SUITE_ENV python \$NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_metric_caching.py \
    train_test_split=e2e_suite_two_stage metric_cache_path=\$NAVSIM_EXP_ROOT/metric_cache_suite"
step 9_pdm_score_suite_cv "$SUITE_ENV python \$NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py \
    agent=constant_velocity_agent experiment_name=cv_suite_two_stage train_test_split=e2e_suite_two_stage \
    metric_cache_path=\$NAVSIM_EXP_ROOT/metric_cache_suite"
step 9_csv_suite_cv "csv_two_stage $(newest "$NAVSIM_EXP_ROOT/cv_suite_two_stage/*/*.csv")"
step 9_evaluate_suite_cv "drivedpo evaluate --agent constant_velocity --scenes $SUITE --two-stage $SUITE/two_stage_mapping.yaml \
    --out \$NAVSIM_EXP_ROOT/drivedpo_evaluate_suite_cv --quiet --force"
# EP / scores: our PDM-Closed references and 1 m centerlines against NAVSIM's plans on the GPKG (docs/navsim_v2.md)
step 9_compare_suite_cv "python $HERE/compare_two_stage_v2.py --navsim $(newest "$NAVSIM_EXP_ROOT/cv_suite_two_stage/*/*.csv") \
    --ours \$NAVSIM_EXP_ROOT/drivedpo_evaluate_suite_cv/pdm_scores.csv --token-map \$E2E_ROOT/data_suite/token_map.json \
    --tol 1e-3 --tol-ep 1e-2"
step 9_swap_reference "$SUITE_ENV python $HERE/swap_reference_v2.py --suite $SUITE --metric-cache \$NAVSIM_EXP_ROOT/metric_cache_suite \
    --out \$E2E_ROOT/suite_navref --centerline"
step 9_evaluate_suite_cv_navref "drivedpo evaluate --agent constant_velocity --scenes \$E2E_ROOT/suite_navref \
    --two-stage \$E2E_ROOT/suite_navref/two_stage_mapping.yaml --out \$NAVSIM_EXP_ROOT/drivedpo_evaluate_suite_cv_navref --quiet --force"
step 9_compare_suite_cv_navref "python $HERE/compare_two_stage_v2.py --navsim $(newest "$NAVSIM_EXP_ROOT/cv_suite_two_stage/*/*.csv") \
    --ours \$NAVSIM_EXP_ROOT/drivedpo_evaluate_suite_cv_navref/pdm_scores.csv --token-map \$E2E_ROOT/data_suite/token_map.json \
    --tol 1e-9"
# the DriveDPO agent on the suite (a few minutes more): SUITE_AGENT=1
if [ "${SUITE_AGENT:-0}" = 1 ]; then
step 9_pdm_score_suite_drivedpo "$SUITE_ENV"' python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_pdm_score.py agent=drivedpo_agent \
    experiment_name=drivedpo_eval_suite_two_stage train_test_split=e2e_suite_two_stage \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy metric_cache_path=$NAVSIM_EXP_ROOT/metric_cache_suite \
    "agent.checkpoint_path='"'$CK2'"'"'
step 9_csv_suite_drivedpo "csv_two_stage $(newest "$NAVSIM_EXP_ROOT/drivedpo_eval_suite_two_stage/*/*.csv")"
step 9_submission_suite "$SUITE_ENV"' python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_create_submission_pickle.py agent=drivedpo_agent \
    experiment_name=drivedpo_submission_suite_two_stage train_test_split=e2e_suite_two_stage \
    agent.vocabulary_path=$NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy \
    team_name=TEAM authors=AUTHORS email=EMAIL institution=INSTITUTION country=COUNTRY \
    "agent.checkpoint_path='"'$CK2'"'"'
step 9_submit_check_suite "drivedpo submit --check $(newest "$NAVSIM_EXP_ROOT/drivedpo_submission_suite_two_stage/*/submission.pkl") \
    --two-stage $SUITE/two_stage_mapping.yaml --scenes $SUITE"
fi

finish "6_submission_navtest_filter is expected to exit 1 (NAVSIM v2.2's own limitation, docs/navsim_v2.md)."
