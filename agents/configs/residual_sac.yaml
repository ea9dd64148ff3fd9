# Residual SAC on OCTScanBacklash-v0 (the shipped agents/models/residual_sac_backlash.agent.zip, 250k steps;
# the 100k-step one is residual_sac_backlash_100k.agent.zip):
# the residual corrects the paper's QP servo (safety=False; the default safety layer stalls on
# this env) + the adaptive inverse-backlash feed-forward (online width estimates) + the
# complementary filter on the measured image position (baselines.image_filter); no privileged
# information. Image error weighted up and progress down so the agent does not trade accuracy for
# speed along the gated path.
residual: true
base_policy: adaptive_inverse_filtered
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
