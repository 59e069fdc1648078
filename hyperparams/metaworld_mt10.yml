# MT10 at the standard budget (pip install "sb3-erp[metaworld]"; docs/METAWORLD.md): 2e7 steps in
# all, 2M per task. MTPPO's values are Meta-World+'s MT10 PPO (rainx0r/metaworld-algorithms,
# examples/multi_task/ppo_mt10.py and the defaults of the configs it uses):
#   rollouts of 10,000 steps per task (100,000 steps an update): Meta-World+ steps one env per
#     task for 10,000 steps (20 whole 500-step episodes); here 10 copies per task step 1,000 each
#     (n_envs 10 x n_steps 1000: 2 whole episodes each), the same 20 episodes of one policy per
#     task and rollout, collected 1.6x faster (measured: 28 s against 44 s an iteration);
#     16 epochs x 32 gradient steps (batch_size 3125 of the 100,000: SB3 warns that 3125 does
#     not divide one task's 10,000, which only the joint update uses), gamma 0.99, gae_lambda 0.97,
#     clip 0.2, entropy 5e-3, Adam 3e-4, max_grad_norm 1.0, advantages not normalised;
#   one-hot task id in the input (Meta-World+'s use_one_hot).
# The network: 64 x 64 tanh (garage's MTPPO MT10 size, as hyperparams/metaworld.yml), not
# Meta-World+'s 3 x 400 ReLU (entry mtppo-400): its first iteration here took 12.8 minutes with
# the 2-core machine shared by two other runs (about 8.5 minutes of one core, mostly the update:
# 16 epochs of 100,000 samples through two 3 x 400 networks), i.e. ~30 core-hours for the 200
# iterations of a run; Meta-World+ trains on a GPU.
# What differs, and cannot be set here: Meta-World+ fits a linear feature baseline instead of a
# value network (SB3's PPO has a value network: the policy's size here, vf_coef 0.5, one optimizer
# with the policy) and takes its log-std from a state-dependent head (SB3: one state-independent
# log-std per action); its observations and rewards are not normalised (normalize: false here too).
# Evaluation: Meta-World's 50 episodes per task of the final policy (sb3-erp metaworld).

mtppo: &base
  envs: [Meta-World/MT10]
  n_envs: 10
  normalize: false
  policy: 'SharedMlpPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  n_episodes: null
  n_timesteps: 20000000
  n_steps: 1000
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

mtppo-400:                   # Meta-World+'s network: 3 x 400 ReLU policy (and value network)
  <<: *base
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU)"

# Per-task modules at the same budget and PPO settings, 64 x 64 tanh modules.
# Each module trains on its own task's 10,000 steps: batch_size 313 gives it Meta-World+'s 32
# gradient steps an epoch (31 of 313 and one of 297).
# A random choice reads no returns, so random-mlp evaluates the other tasks only every 100th
# main-loop iteration (18 times a run, for the records): 92% of its 20M steps train (MTPPO: 100%).
# At the paper's every-iteration evaluation (random-mlp-eval1) nine of ten rollouts evaluate and
# 12% of the steps train.
random-mlp: &random_mlp
  <<: *base
  policy: 'IndependentMlpPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  batch_size: 313
  task_selection: random
  jumpstart_iterations: 5
  eval_every: 100
random-mlp-eval1:            # the paper's evaluation of every other task at every iteration
  <<: *random_mlp
  eval_every: 1

erp-bpnn:
  <<: *base
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  batch_size: 313
  task_selection: erp
  jumpstart_iterations: 5
  eval_every: 10

# TOPPO's vanilla MT-PPO, value by value (NAIVlab/TOPPO, NeurIPS 2026: README's MT10 table, 85.2 +- 6.5
# over 10 seeds; experiments/metaworld_ppo/configs/ppo_mt10_vanilla_rfv2.yaml, mtrl/algos/multitask_ppo.py):
#   network.actor/critic [400, 400, 400], activation relu  -> net_arch [400, 400, 400], nn.ReLU (separate
#     actor and critic, as SB3 builds a list net_arch);
#   env.num_envs 10, training.step_per_collect 100,000     -> 10 copies x 1,000 steps of each task (the same
#     10,000 steps a task and collect; TOPPO: one env per task, 10,000 steps each);
#   repeat_per_collect 16, batch_size 3125                 -> n_epochs 16, batch_size 3125 (the base's);
#   minibatch_sampling stratified                          -> minibatch_sampling: stratified (31 minibatches
#     an epoch, each 312-313 rows of every task);
#   learning_rate 3e-4, gamma 0.99, max_grad_norm 1.0, gae_lambda 0.97, clip_range 0.2, ent_coef 0.005
#                                                          -> the base's values;
#   value_clip true (Tianshou: the larger of the clipped and unclipped errors, clipped at eps_clip 0.2)
#                                                          -> clip_range_vf 0.2, value_clip_loss: max;
#   vf_coef 0.001                                          -> vf_coef 0.001;
#   advantage_normalization true (per task within each minibatch, multitask_ppo.py)
#                                                          -> normalize_advantage, advantage_normalization: task;
#   recompute_advantage true                               -> recompute_advantages: true;
#   reward_normalization_method null, use_popart false, ln_critic false -> normalize: false, no PopArt/LN;
#   env: use_one_hot, max_episode_steps 500, terminate_on_success false, v2 reward -> our MT10 envs' settings;
#   training.epoch 100 x step_per_epoch 200,000 = 2e7     -> n_timesteps 2e7.
# What remains different: TOPPO's actor (train.py: MultiTaskActor with unbounded=True, actor_head [])
# has one output layer for every task, as here (MT10's tasks share one action space, so one head), an
# unsquashed mean and actions clipped to the box, as here, but one log-std per task (sigma_param, clamped
# to [-20, 2]) where SharedMlpPolicy keeps one per head, so here the ten tasks share one
# (policy_kwargs log_std_per_task=True gives TOPPO's; pilot-vanilla-task-std); torch's default
# initialisation there (no orthogonal init in train.py or networks.py), SB3's orthogonal one here
# (ortho_init=False gives torch's; pilot-vanilla-torch-init); Adam's eps 1e-8 there (Tianshou's
# AdamOptimizerFactory default), SB3 PPO's 1e-5 here (policy_kwargs optimizer_kwargs=dict(eps=1e-8) gives
# TOPPO's; pilot-vanilla-adam-eps); Meta-World 3.0.0 with MuJoCo 3.4-3.8
# there, metaworld 3.1 with its pinned MuJoCo 3.3.0 here (the same v3 task code: metaworld's diff
# 3.0.0..3.1.1 adds only render sizes and a camera); TOPPO evaluates one episode per each of the 50
# goals, Meta-World's evaluation here draws 50 episodes per task (these two measured on final
# policies, under a point each: docs/METAWORLD.md); GPU float32 there, CPU here.
mtppo-vanilla: &vanilla
  <<: *base
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU)"
  vf_coef: 0.001
  normalize_advantage: true
  advantage_normalization: task
  clip_range_vf: 0.2
  value_clip_loss: max
  recompute_advantages: true
  minibatch_sampling: stratified
# TOPPO's critic conditioning that applies to one shared network without per-task gradient surgery:
# a LayerNorm critic (ln_critic) and per-task PopArt (use_popart, Welford statistics, min std 0.01).
mtppo-vanilla-lnc-popart: &lnc_popart
  <<: *vanilla
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU, critic_layer_norm=True, popart=True)"

# Pilots (5M steps, docs/METAWORLD.md "Pilots"): which difference carries the gap.
pilot-vanilla:
  <<: *vanilla
  n_timesteps: 5000000
pilot-lnc-popart:
  <<: *lnc_popart
  n_timesteps: 5000000
# TOPPO's actor and initialisation, one at a time (the differences the header lists):
pilot-vanilla-task-std:      # one log-std per task, as TOPPO's sigma_param (here: one for all ten)
  <<: *vanilla
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU, log_std_per_task=True)"
  n_timesteps: 5000000
pilot-vanilla-torch-init:    # torch's default initialisation, as TOPPO's (here: SB3's orthogonal one)
  <<: *vanilla
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU, ortho_init=False)"
  n_timesteps: 5000000
pilot-vanilla-adam-eps:      # Adam's eps 1e-8, as TOPPO's (Tianshou's AdamOptimizerFactory; here: SB3 PPO's 1e-5)
  <<: *vanilla
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU, optimizer_kwargs=dict(eps=1e-8))"
  n_timesteps: 5000000
pilot-weights:               # the network and the loss weights only: SB3's update otherwise
  <<: *base
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU)"
  vf_coef: 0.001
  normalize_advantage: true
  n_timesteps: 5000000
pilot-no-value-clip:
  <<: *vanilla
  clip_range_vf: null
  n_timesteps: 5000000
pilot-no-recompute:
  <<: *vanilla
  recompute_advantages: false
  n_timesteps: 5000000
pilot-mixed:
  <<: *vanilla
  minibatch_sampling: mixed
  n_timesteps: 5000000
pilot-adv-minibatch:
  <<: *vanilla
  advantage_normalization: minibatch
  n_timesteps: 5000000
pilot-vanilla-64:
  <<: *vanilla
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  n_timesteps: 5000000

# Per-task modules with the vanilla MT-PPO's update: an independent 3 x 400 ReLU actor and critic per
# task, its loss weights, value clipping and recomputed advantages (stratified minibatches and per-task
# normalisation are the same as SB3's for a one-task update). batch_size 2500: 4 minibatches x 16 epochs,
# 64 optimiser steps an iteration, about 118,000 a run (1,838 iterations) against mtppo-vanilla's
# 200 x 16 x 31 = 99,200 on the same 2e7 samples.
random-mlp-vanilla: &random_mlp_vanilla
  <<: *random_mlp
  policy_kwargs: "dict(net_arch=[400, 400, 400], activation_fn=nn.ReLU)"
  batch_size: 2500
  vf_coef: 0.001
  normalize_advantage: true
  clip_range_vf: 0.2
  value_clip_loss: max
  recompute_advantages: true
pilot-random-mlp:            # the committed random-mlp (64 x 64 tanh, SB3's loss weights) at 5M
  <<: *random_mlp
  n_timesteps: 5000000
pilot-random-mlp-vanilla:
  <<: *random_mlp_vanilla
  n_timesteps: 5000000
pilot-random-mlp-vanilla-64:
  <<: *random_mlp_vanilla
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  n_timesteps: 5000000

# The learner's choice of task (docs/METAWORLD.md, "Choosing the task"): pilots at 5M steps of per-task
# modules with the settings of pilot-random-mlp (the committed random-mlp: 64 x 64 tanh modules, SB3's
# loss weights), one task selector an arm against pilot-random-mlp's uniform choice. Every selector reads
# the success rates the run records (the trained task's rollouts, and the other tasks' evaluations every
# 100th main-loop iteration, the same in every arm).
pilot-choice-progress: &choice      # learning progress on the success rate (TSCL's absolute progress)
  <<: *random_mlp
  n_timesteps: 5000000
  task_selection: success-progress
  success_rule: progress
pilot-choice-difficulty:            # hard tasks first (1 - mean success; SMT's prioritisation)
  <<: *choice
  success_rule: difficulty
pilot-choice-plr:                   # PLR's rank prioritisation (temperature 0.1) of the progress, staleness 0.1
  <<: *choice
  prioritization: rank
  rank_temperature: 0.1
  staleness: 0.1
pilot-choice-erp-success:           # ERP (argmax of the 5-point slope) on the success rate
  <<: *random_mlp
  n_timesteps: 5000000
  task_selection: erp
  erp_returns: success

# The learner's choice at the standard budget (docs/METAWORLD.md, "Choosing the task"): uniform choice
# against the pilots' closest rival to it, PLR's rank prioritisation of success-rate progress with
# staleness (pilot-choice-plr), per-task 64 x 64 tanh modules at random-mlp's settings, 10 seeds each,
# paired by seed, from one frozen checkout (docs/results/sweep_mt10_choice.txt). choice-uniform is
# random-mlp under its own name, so that its records are all of one checkout.
choice-uniform:
  <<: *random_mlp
choice-plr:
  <<: *random_mlp
  task_selection: success-progress
  success_rule: progress
  prioritization: rank
  rank_temperature: 0.1
  staleness: 0.1
