# Residual SAC on OCTScanBacklash-v0 on the play-aware base (baselines.play_estimator): the
# paper's QP servo (safety=False, as residual_sac.yaml) on the joint estimate of a grid Bayes
# filter over each joint's play (width range and noise specification: prior knowledge, no
# privileged information), the image position filtered with the estimated motion, and the inverse
# feed-forward with the filter's widths. Otherwise the settings of residual_sac.yaml. The shipped
# residual_sac (250k steps, --n-envs 4 --seed 0; 1,208 s on 2026-12-23): held-out 10000-10019
# 0.79 +- 0.04 px, coverage 1.000, 0 violations (the base alone 0.83, the paper's QP 2.66).
residual: true
base_policy: play_estimator
scale: 0.15
residual_penalty: 0.3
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
