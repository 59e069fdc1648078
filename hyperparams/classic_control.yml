# A discrete task set: CartPole-v1 + Acrobot-v1 (observations 4 and 6 values, padded onto 6;
# Discrete(2) and Discrete(3) actions), ERP-BPNN, its baselines and MTPPO. One PPO setting serves
# both tasks, taken from rl-zoo3's entries (rl_zoo3/hyperparams/ppo.yml):
#   n_steps 256, gamma 0.99, gae_lambda 0.94, normalize: Acrobot-v1's;
#   batch_size 256, ent_coef 0.0: CartPole-v1's (and Acrobot's ent_coef);
#   n_epochs 10: between CartPole's 20 and Acrobot's 4; learning_rate 3e-4, clip 0.2: SB3's
#   defaults (CartPole's lin_0.001 / lin_0.2 schedules would tie the rows to the budget);
#   net_arch [64, 64] tanh: SB3's MlpPolicy default, which both entries use.
# Budget: rl-zoo3 trains CartPole for 1e5 steps and Acrobot for 1e6; here 5e5 steps in all.

erp-bpnn: &base
  envs: [CartPole-v1, Acrobot-v1]
  n_envs: 8
  normalize: true
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  n_episodes: null
  n_timesteps: 500000
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.94
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  jumpstart_iterations: 20
  task_selection: erp
  window: 5

random-bpnn:
  <<: *base
  task_selection: random

random-mlp:
  <<: *base
  policy: 'IndependentMlpPolicy'
  task_selection: random

mtppo:                       # one shared network, one-hot task id, every task every iteration
  <<: *base
  policy: 'SharedMlpPolicy'
  jumpstart_iterations: 0
