# Residual SAC on OCTScanBacklash-v0 trained with scene randomization (scenario="random": a new
# feasible scene at every reset), on scene-independent inputs (features: relative) and with a
# small residual (scale 0.05, residual_penalty 1.0): the shipped residual_sac_backlash_random
# (alias residual_sac_random). Command: octscan train --config
# agents/configs/residual_sac_small_random.yaml --timesteps 60000 --n-envs 4 --seed 0 (~7 min on
# one core). Measured 2026-12-15: fixed scene (20 seeds from 10000) 2.01 +- 0.12 px, coverage
# 0.997; random scenes (seeds 24000-24019) 2.11 +- 0.27 px, coverage 0.995, 0 violations; the QP
# 2.66 / 0.971 and 2.65 / 0.969. It keeps an advantage over the QP off the training scene, which the
# larger residuals (scale 0.15: residual_sac_random.yaml, residual_sac_relative_random.yaml) lose,
# but stays behind its own base alone (qp-adaptive-inverse: 1.76 / 1.87 px). With full inputs
# instead of relative ones the same settings break the fixed scene (coverage 0.47).
residual: true
base_policy: adaptive_inverse_filtered
features: relative
scale: 0.05
residual_penalty: 1.0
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
  scenario: random
