# Residual SAC on OCTScanBacklash-v0 on the play-aware base with the fused image measurement
# (servo_kwargs tip_fusion, camera_gain: baselines.play_estimator; probe_px averaged with the real
# camera's tip_px moved to F_c0, the board camera filtered with the estimated tendon motion), made
# cheap: flat features, torch's fused Adam, one SAC update every two vector steps of 4 envs (one
# per 8 transitions), and the progress weight halved (x0.25; x0.5 ended at 0.78 px held out, 201
# steps per episode; x0.1 stalled on the play-aware base). The shipped residual_sac (250k steps,
# --n-envs 4 --seed 0; 630 s on 2026-12-23 with another run on the second core): held-out
# 10000-10019 0.745 +- 0.046 px, coverage 0.999, 0 violations (its base alone 0.74, the QP 2.66).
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
  gradient_steps: 1
eval_freq: 20000
n_eval_episodes: 5
checkpoint_freq: 50000
env_kwargs:
  config:
    reward:
      safety: 100.0
      image: 3.0
      progress: 0.25
