# Residual SAC on OCTScanBacklashVision-v0, trained through the vision pipeline itself (the shipped
# agents/models/residual_sac_backlash_vision.agent.zip, 300k + 200k steps, its 420k checkpoint): the
# residual corrects the paper's QP servo (safety=False) + the adaptive inverse-backlash feed-forward
# (online width estimates, the vision dead zone of baselines.inverse_backlash). No image filter: the
# pipeline's EKF filters already, and the filtered base is worse here. Otherwise as
# residual_sac.yaml. (The residual on the paper's servo alone: residual_sac_vision.yaml.)
residual: true
base_policy: adaptive_inverse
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
checkpoint_freq: 20000
env_kwargs:
  config:
    reward:
      safety: 100.0
      image: 3.0
      progress: 0.5
