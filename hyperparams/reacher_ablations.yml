# ERP ablations on the paper protocol: each entry is ERP-BPNN (reacher.yml's
# erp-bpnn) with one thing changed. Compare each with random-bpnn and erp-bpnn of reacher.yml,
# whose runs are committed in docs/results/runs/.
#   sb3-erp reproduce --config hyperparams/reacher_ablations.yml --methods <entries> --seeds 5

erp-raw: &paper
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
  erp_returns: raw             # ERP on raw returns: every arm's noise on one scale
  checkpoint_every: 1
  fused: true

erp-w10:
  <<: *paper
  erp_returns: normalized
  window: 10

erp-w20:
  <<: *paper
  erp_returns: normalized
  window: 20

erp-eval64:                    # 4 rollouts = 64 episodes per evaluated task and iteration
  <<: *paper
  erp_returns: normalized
  eval_rollouts: 4

erp-abs:
  <<: *paper
  erp_returns: normalized
  erp_absolute: true

erp-softmax:                   # temperature on the scale of ERP: its spread is about 0.06-0.11
  <<: *paper                   # (std over the main loop, committed erp-bpnn seed 0)
  erp_returns: normalized
  selection: softmax
  temperature: 0.05

erp-epsilon:
  <<: *paper
  erp_returns: normalized
  selection: epsilon
  epsilon: 0.1

tscl-online:                   # TSCL's defaults: alpha 0.1, epsilon-greedy 0.1
  <<: *paper
  erp_returns: normalized
  task_selection: tscl-online
  teacher_alpha: 0.1
  selection: epsilon
  epsilon: 0.1

tscl-window:                   # TSCL's window of 10 scores
  <<: *paper
  erp_returns: normalized
  task_selection: tscl-window
  window: 10
  selection: epsilon
  epsilon: 0.1

tscl-sampling:                 # Thompson sampling over the last 10 score changes
  <<: *paper
  erp_returns: normalized
  task_selection: tscl-sampling
  window: 10
  epsilon: 0.1

round-robin:
  <<: *paper
  erp_returns: normalized
  task_selection: round-robin
