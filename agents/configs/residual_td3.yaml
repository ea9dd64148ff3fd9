# Residual TD3 on OCTScanBacklash-v0
residual: true
scale: 0.5
residual_penalty: 0.1
action_noise_sigma: 0.05   # Gaussian exploration noise on the [-1, 1] residual
policy_kwargs:
  net_arch: [128, 128]
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.98
  tau: 0.01
eval_freq: 5000
n_eval_episodes: 5
checkpoint_freq: 10000
env_kwargs:
  config:
    reward:
      safety: 100.0   # a crash must cost more than finishing the path
