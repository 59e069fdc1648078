# MT10 at the standard budget (pip install "sb3-erp[metaworld]"; docs/METAWORLD.md): 2e7 steps in
# all, 2M per task. MTPPO's values are Meta-World+'s MT10 PPO (rainx0r/metaworld-algorithms,
# examples/multi_task/ppo_mt10.py and the defaults of the configs it uses):
#   one env per task, rollouts of 10,000 steps per task (n_envs 1 x n_steps 10000: 100,000 steps
#     an update), 16 epochs x 32 gradient steps (batch_size 3125), gamma 0.99, gae_lambda 0.97,
#     clip 0.2, entropy 5e-3, Adam 3e-4, max_grad_norm 1.0, advantages not normalised;
#   policy 3 x 400 ReLU, one-hot task id in the input (Meta-World+'s use_one_hot).
# What differs, and cannot be set here: Meta-World+ fits a linear feature baseline instead of a
# value network (SB3's PPO has a value network: 3 x 400 ReLU here, vf_coef 0.5, one optimizer
# with the policy) and takes its log-std from a state-dependent head (SB3: one state-independent
# log-std per action); its observations and rewards are not normalised (normalize: false here too).
# Evaluation: Meta-World's 50 episodes per task of the final policy (sb3-erp metaworld).

mtppo: &base
  envs: [Meta-World/MT10]
  n_envs: 1
  normalize: false
  policy: 'SharedMlpPolicy'
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU)"
  n_episodes: null
  n_timesteps: 20000000
  n_steps: 10000
  batch_size: 3125
  n_epochs: 16
  gamma: 0.99
  gae_lambda: 0.97
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.005
  vf_coef: 0.5
  max_grad_norm: 1.0
  normalize_advantage: false
  jumpstart_iterations: 0

# Per-task modules at the same budget and PPO settings, 64 x 64 tanh modules as in
# hyperparams/metaworld.yml (ten 3 x 400 modules with laterals would be ~40 times the arithmetic).
random-mlp:
  <<: *base
  policy: 'IndependentMlpPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  task_selection: random
  jumpstart_iterations: 5

erp-bpnn:
  <<: *base
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  task_selection: erp
  jumpstart_iterations: 5
  eval_every: 10
