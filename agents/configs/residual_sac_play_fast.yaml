# Residual SAC on OCTScanBacklash-v0 on the play-aware base: residual_sac_play.yaml with the
# same number of SAC updates per transition (one per vector step of 4 envs) made cheaper:
# flat features (one Box and an MlpPolicy instead of SB3's Dict path), two updates every two
# vector steps (half the calls into SB3's train()), and torch's fused Adam.
flat_features: true
residual: true
base_policy: play_estimator
scale: 0.15
residual_penalty: 0.3
servo_kwargs:
  safety: false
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
      progress: 0.5
