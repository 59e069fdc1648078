# Evaluating the other tasks less often (MultiTaskPPO's eval_every), on the paper
# protocol: reacher.yml's erp-bpnn with the other tasks evaluated at every 3rd main-loop
# iteration only (2 of 5 episodes evaluation instead of 2 of 3). Compare with erp-bpnn and
# random-bpnn of reacher.yml, whose runs are committed in docs/results/runs/.
# random-bpnn-eval3 and random-mlp-eval3 are the random baselines with the same eval_every, so
# that the budget effect (more training episodes) and the selection effect are told apart.
#   sb3-erp reproduce --config hyperparams/reacher_eval_every.yml --seeds 5
erp-bpnn-eval3: &eval3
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
  eval_every: 3

random-bpnn-eval3:
  <<: *eval3
  task_selection: random

random-mlp-eval3:
  <<: *eval3
  policy: 'IndependentMlpPolicy'
  task_selection: random
