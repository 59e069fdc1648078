# Meta-World (pip install "sb3-erp[metaworld]"): ERP-BPNN, its baselines and MTPPO on a set of
# Meta-World v3 tasks (docs/METAWORLD.md). `envs` takes task ids (Meta-World/reach-v3) or a whole
# benchmark (Meta-World/MT10, MT25, MT50). Each value's source:
#   net_arch [64, 64] tanh: garage's MTPPO/MTTRPO MT10 examples (64x64 tanh policy and value);
#   gamma 0.99, gae_lambda 0.95, clip_range 0.2: garage's MTPPO (mtppo_metaworld_mt1_push.py);
#   learning_rate 3e-4, n_epochs 10, vf_coef 0.5, max_grad_norm 0.5, ent_coef 0: SB3's PPO defaults;
#   n_envs 4 x n_steps 500: one 500-step episode per copy, 2,000 steps per task and iteration
#     (garage collects 1,024+ steps per task and epoch, in whole episodes);
#   batch_size 250: 8 minibatches per epoch, as SB3's default 64 of 2,048... at this rollout size;
#   normalize: observations and rewards, as every other sb3-erp config (garage normalizes envs too);
#   eval_every 4 (ERP methods): with 4 tasks, evaluating every other task every iteration makes
#     3 of 4 episodes evaluation; every 4th iteration makes it 3 of 7 (docs/METAWORLD.md measures it).
# The task set below is the benchmark this machine can afford (docs/METAWORLD.md): four MT10 tasks
# that PPO learns at small budgets. The full benchmark: envs: [Meta-World/MT10] and a larger budget.

erp-bpnn: &base
  envs: [Meta-World/reach-v3, Meta-World/drawer-close-v3, Meta-World/button-press-topdown-v3, Meta-World/window-open-v3]
  n_envs: 4
  normalize: true
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  n_episodes: null
  n_timesteps: 2000000
  n_steps: 500
  batch_size: 250
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  jumpstart_iterations: 20
  task_selection: erp
  window: 5
  eval_every: 4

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

# The controlled study (docs/METAWORLD.md): {ERP, random} x {BPNN, independent MLP}, ERP-BPNN on
# raw returns, and MTPPO, 10 seeds each, paired by seed (docs/results/sweep_metaworld.txt).
erp-mlp:                     # ERP's choice without laterals: against random-mlp, the schedule's effect
  <<: *base
  policy: 'IndependentMlpPolicy'

erp-bpnn-raw:                # ERP on raw returns: against erp-bpnn, the normalised signal's effect
  <<: *base
  erp_returns: raw

erp-bpnn-scaled:             # ERP on scale-free progress (raw slope over the task's own recent spread)
  <<: *base
  erp_returns: scaled

erp-bpnn-success:            # ERP on the success rate's slope
  <<: *base
  erp_returns: success
