# Residual SAC on OCTScanBacklash-v0 (the committed agents/models/residual_sac_backlash.agent.zip)
residual: true
scale: 0.5            # residual authority: fraction of dq_max
residual_penalty: 0.1 # reward weight on -||a||^2 / 5
policy_kwargs:
  net_arch: [128, 128]
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.98
  tau: 0.01
  ent_coef: auto_0.05
eval_freq: 5000
n_eval_episodes: 5
checkpoint_freq: 10000
env_kwargs:
  config:
    reward:
      safety: 100.0   # a crash must cost more than finishing the path (the per-step terms are negative)
