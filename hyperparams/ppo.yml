# Single-task PPO baselines through rl-zoo3 itself:
#   python -m rl_zoo3.train --algo ppo --gym-packages sb3_erp.envs --env sb3_erp/Reacher3DoF-v0 --conf-file hyperparams/ppo.yml
# rl-zoo3's Reacher entry, with the paper's rollout (8 envs x 100 steps) and module size ([2, 2, 2], tanh).

reacher: &reacher
  normalize: true
  n_envs: 8
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 32
  n_steps: 100
  gamma: 0.9
  learning_rate: 0.000104019
  ent_coef: 7.52585e-08
  clip_range: 0.3
  n_epochs: 5
  gae_lambda: 1.0
  max_grad_norm: 0.9
  vf_coef: 0.950368
  policy_kwargs: "dict(net_arch=[2, 2, 2], activation_fn=nn.Tanh)"

sb3_erp/Reacher2DoF-v0:
  <<: *reacher

sb3_erp/Reacher3DoF-v0:
  <<: *reacher

sb3_erp/Reacher4DoF-v0:
  <<: *reacher
