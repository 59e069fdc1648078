# Options that cut BPNN's N^2 laterals, on the paper protocol: each entry is
# reacher.yml's erp-bpnn with one thing changed. Compare with erp-bpnn and random-bpnn of
# reacher.yml, whose runs are committed in docs/results/runs/.
#   sb3-erp reproduce --config hyperparams/reacher_laterals.yml --methods erp-bpnn-sources1 --seeds 3
#   sb3-erp reproduce --config hyperparams/reacher_laterals.yml --methods erp-bpnn-rank1 --seeds 3

# Subset laterals: each module receives laterals from the module before it in task order,
# cyclically (2-DoF <- 4-DoF, 3-DoF <- 2-DoF, 4-DoF <- 3-DoF), not from both others.
erp-bpnn-sources1:
  envs: [sb3_erp/Reacher2DoF-v0, sb3_erp/Reacher3DoF-v0, sb3_erp/Reacher4DoF-v0]
  n_envs: 8
  normalize: true
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[2, 2, 2], activation_fn=nn.Tanh, lateral_sources=1)"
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

# Low-rank laterals: the laterals into each layer of a module as one map A B of rank 1 (a
# module's two sources x 2 units projected to 1 value, then expanded to the layer's 2 units;
# full laterals are 2 x 4 maps of rank <= 2).
erp-bpnn-rank1:
  envs: [sb3_erp/Reacher2DoF-v0, sb3_erp/Reacher3DoF-v0, sb3_erp/Reacher4DoF-v0]
  n_envs: 8
  normalize: true
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[2, 2, 2], activation_fn=nn.Tanh, lateral_rank=1)"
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
