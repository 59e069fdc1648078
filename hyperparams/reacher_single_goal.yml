# The "single goal" reading of the paper's experiment: the configuration of
# reacher.yml, except that every episode of every arm has the same goal. For seed k the goal is
# drawn once from Reacher-v5's goal distribution with a generator seeded with k
# (sb3_erp.envs.reacher.single_goal), so the five seeds of the protocol see five goals.

erp-bpnn: &paper
  envs: [sb3_erp/Reacher2DoF-v0, sb3_erp/Reacher3DoF-v0, sb3_erp/Reacher4DoF-v0]
  n_envs: 8
  normalize: true
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[2, 2, 2], activation_fn=nn.Tanh)"
  n_episodes: 100000
  n_steps: 100
  batch_size: 32
  n_epochs: 5
  gamma: 0.9
  gae_lambda: 1.0
  learning_rate: 0.000104019
  clip_range: 0.3
  ent_coef: 7.52585e-08
  vf_coef: 0.950368
  max_grad_norm: 0.9
  jumpstart_iterations: 20
  task_selection: erp
  window: 5
  selection: argmax
  erp_returns: normalized
  checkpoint_every: 1
  fused: true
  goal: seed                 # one goal per run, drawn with the run's seed, the same for every arm

random-bpnn:
  <<: *paper
  task_selection: random

random-mlp:
  <<: *paper
  policy: 'IndependentMlpPolicy'
  task_selection: random
