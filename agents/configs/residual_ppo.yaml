# Residual PPO on OCTScanBacklash-v0
residual: true
scale: 0.5
residual_penalty: 0.1
init_log_std: -2.0   # PPO's initial exploration std exp(-2) ~ 0.14 of the residual range
policy_kwargs:
  net_arch: [128, 128]
algo_kwargs:
  learning_rate: 0.0003
  n_steps: 2048
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
eval_freq: 10000
n_eval_episodes: 5
checkpoint_freq: 20000
env_kwargs:
  config:
    reward:
      safety: 100.0   # a crash must cost more than finishing the path
