# DriveDPO agent for NAVSIM v1.1 -- LIGHT config for CPU training: camera + LiDAR (the paper's C&L fusion at
# reduced width: stitched cam_l0|cam_f0|cam_r0 at 64x256, LiDAR BEV 64x64), ResNet-18 at width 0.25, d_model 64,
# one decoder layer (2.0 M parameters with 40-pose anchors; `use_camera: false` gives the 1.26 M LiDAR-only model).
# Package data (navsim_drivedpo/agent/configs/agent/): with the package installed, NAVSIM's scripts find it as
# `agent=drivedpo_agent_light` through the Hydra search-path plugin hydra_plugins/drivedpo_searchpath.  Without Hydra:
#   navsim_drivedpo.agent.agent_from_yaml(navsim_drivedpo.agent.shipped_agent_yaml("drivedpo_agent_light"), ...)
# Keys are DriveDPOAgent constructor arguments (see agent_configs/README.md).
_target_: navsim_drivedpo.agent.DriveDPOAgent
_convert_: 'all'

config:                       # DriveDPOModelConfig fields; preset: default | light
  preset: light
  use_camera: true             # C&L; the synthetic suite renders cam_l0/f0/r0 (docs/scene_model.md)

vocabulary_path: null         # null = the shipped drivedpo_synthetic_256.npy (or $DRIVEDPO_VOCABULARY);
                              # paper setup: the (8192, 40, 3) navtrain vocabulary
checkpoint_path: null         # loaded by initialize() (run_pdm_score / submission); null = no weights
init_checkpoint_path: null    # loaded at construction (training start, e.g. the stage-1 policy for loss=dpo)
pdms_cache_path: null         # per-anchor PDM scores (navsim_drivedpo.caches.PDMSCache); needed for training
use_checkpoint_vocabulary: false

loss: distill                 # distill (stage 1) | dpo (stage 2, Safety DPO) | score (score-learning baseline)
lr: 1.0e-4
weight_decay: 0.0
trajectory_sampling:          # output of compute_trajectory: NAVSIM v1.1's default, 8 poses at 0.5 s (the
  time_horizon: 4             # selected anchor resampled). The anchors' own 40 poses at 0.1 s: override
  interval_length: 0.5        # agent.trajectory_sampling.interval_length=0.1, or agent.trajectory_sampling=null
imitation_poses: navsim       # navsim: 2 Hz poses vs the 8-pose human target | anchors: all anchor poses
missing_camera: zeros         # zeros | omit | error, when camera images are missing
dpo_seed: 0
score_head_hidden: 64

distillation:                 # DistillationConfig
  w1: 0.1
  w2: 1.0
  use_heading: false
  heading_weight: 1.0

safety_dpo:                   # SafetyDPOConfig (its distillation = the block above)
  num_samples: 1024            # capped at N (all 256 anchors of the default vocabulary)
  with_replacement: false
  rejection: imitation        # imitation | distance | vanilla
  # tau: the PDMS threshold of the rejected anchor (PDMS < tau); default scoring.metric_sets.TAU
  beta: 0.1
  kl_weight: 0.01
  distill_weight: 0.1          # at 1.0 the auxiliary swamps the DPO gradient (docs/training.md)
  reference_refresh_epochs: 1

score_learning:               # ScoreLearningConfig (loss=score)
  imitation_weight: 1.0
  imitation_sigma: 1.0
  inference_imitation_weight: 0.1
