# ERP-BPNN and its baselines on the 2-, 3- and 4-DoF reachers, in rl-zoo3's format.
# PPO hyperparameters: rl-zoo3's Reacher entry (rl_zoo3/hyperparams/ppo.yml, "Reacher-v2"), with
# the paper's rollout size: 8 envs x 100 steps = 2 episodes of 50 steps per env and iteration.
# Schedules may be written "lin_<initial value>"; policy_kwargs is a Python expression (rl-zoo3's
# convention, evaluated with torch.nn as ``nn``); `callback` takes rl-zoo3's callback syntax.

erp-bpnn: &paper
  envs: [sb3_erp/Reacher2DoF-v0, sb3_erp/Reacher3DoF-v0, sb3_erp/Reacher4DoF-v0]
  n_envs: 8
  normalize: true            # per-task VecNormalize, rewards clipped to (-10, 10)
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[2, 2, 2], activation_fn=nn.Tanh)"
  n_episodes: 100000         # across tasks, training and evaluation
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
  jumpstart_iterations: 20   # K_init
  task_selection: erp        # erp | random
  window: 5                  # ERP window w
  selection: argmax          # argmax | softmax | epsilon (ERP only)
  erp_returns: normalized    # normalized (the paper) | raw
  checkpoint_every: 1        # iterations between checkpoints (a kill loses at most one)
  fused: true                # numpy rollouts and updates (SB3's results to float32 rounding); false: SB3's own

random-bpnn:
  <<: *paper
  task_selection: random

random-mlp:
  <<: *paper
  policy: 'IndependentMlpPolicy'
  task_selection: random

# MTPPO (garage's and Meta-World's multi-task baseline): one network for every task, a one-hot
# task id in its input, every task's rollout and one PPO update on all of them each iteration.
mtppo:
  <<: *paper
  policy: 'SharedMlpPolicy'
  jumpstart_iterations: 0
