# residual_sac_fused.yaml with two SAC updates every two vector steps of 4 envs (one per 4
# transitions, twice the shipped residual_sac's): more accurate, at the edge of the 15-minute
# budget. Shipped as residual_sac_backlash_full (250k steps, --n-envs 4 --seed 0; 890 s on
# 2026-12-23 alone on the machine, 1,116 s in a first run with other work on the second core):
# held-out 10000-10019 0.711 +- 0.052 px, coverage 0.999, 0 violations, 209 steps per episode (its
# base alone 0.74 at 294 steps; the QP 2.66).
flat_features: true
residual: true
base_policy: play_estimator
scale: 0.15
residual_penalty: 0.3
servo_kwargs:
  safety: false
  tip_fusion: true
  camera_gain: 0.4
policy_kwargs:
  net_arch: [128, 128]
  optimizer_kwargs:
    fused: true
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 200000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.98
  tau: 0.01
  ent_coef: auto_0.05
  train_freq: 2
  gradient_steps: 2
eval_freq: 20000
n_eval_episodes: 5
checkpoint_freq: 50000
env_kwargs:
  config:
    reward:
      safety: 100.0
      image: 3.0
      progress: 0.25
