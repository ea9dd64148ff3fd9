# Residual SAC on OCTScanBacklashVision-v0, trained through the vision pipeline itself (shipped as
# agents/models/residual_sac_backlash_vision_qp.agent.zip): the residual corrects the paper's QP servo
# (safety=False) on the features the pipeline estimates from the camera frame and the B-scan. The
# inverse-backlash bases of residual_sac.yaml are not used here: through the vision pipeline's
# play-aware estimate they fall into a 2-step limit cycle (coverage 0.25-0.48 on 10 seeds).
# Otherwise as residual_sac.yaml.
residual: true
base_policy: qp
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
