# Residual SAC on OCTScanBacklash-v0 with scene randomization on the play-aware base
# (baselines.play_estimator): the settings of residual_sac_small_random.yaml (relative inputs,
# residual scale 0.05, penalty 1.0, scenario random) with base_policy play_estimator. Measured
# 2026-12-23, 100k steps (1,116 s): random scenes 9000-9019 1.18 +- 0.19 px, coverage 0.92, no
# better than its base alone (1.06 +- 0.21 / 0.93); not shipped.
residual: true
base_policy: play_estimator
features: relative
scale: 0.05
residual_penalty: 1.0
servo_kwargs:
  safety: false
policy_kwargs:
  net_arch: [128, 128]
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 200000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.98
  tau: 0.01
  ent_coef: auto_0.05
eval_freq: 20000
n_eval_episodes: 5
checkpoint_freq: 50000
env_kwargs:
  config:
    reward:
      safety: 100.0
      image: 3.0
      progress: 0.5
  scenario: random
