# The field's multi-task PPO on MT10 at 2e7 steps, set beside this folder's records by
#   sb3-erp metaworld docs/results/metaworld_mt10/runs --no-evaluate --out docs/results/metaworld_mt10 \
#     --published docs/results/metaworld_mt10/published.yml
# (format: sb3_erp/experiments/published.py).
source: >-
  NAIVlab/TOPPO (Li, Lin, Qu and Miao, NeurIPS 2026), README.md's table "Meta-World V2, final checkpoint,
  10 seeds (% success, mean ± std)", MT10 column; protocol in experiments/sac_baselines_ars/EVALUATION_PROTOCOL.md,
  vanilla settings in experiments/metaworld_ppo/configs/ppo_mt10_vanilla_rfv2.yaml.
figures:
  - name: vanilla MT-PPO
    mean: 85.2
    std: 6.5
    seeds: 10
    methods: [mtppo, mtppo-vanilla, mtppo-vanilla-lnc-popart, random-mlp]
  - name: TOPPO
    mean: 97.2
    std: 3.1
    seeds: 10
    methods: [mtppo, mtppo-vanilla, mtppo-vanilla-lnc-popart, random-mlp]
differences:
  - >-
    Simulator: Meta-World 3.0.0 with MuJoCo 3.4-3.8 there (3.7.0 for the headline groups), metaworld 3.1
    with its pinned MuJoCo 3.3.0 here (3.1.1 for the mtppo and random-mlp records, 3.1.2 for the later
    ones; metaworld's diff 3.0.0..3.1.1 changes no task code, only render sizes and a camera); the same v3 tasks, the v2 reward, 500-step episodes with bootstrapping at truncation,
    a one-hot task id in a shared network's input. Measured (docs/METAWORLD.md, "One episode per goal, and
    TOPPO's simulator"): metaworld 3.0.0 on MuJoCo 3.3.0 replays our episodes bit for bit, MuJoCo 3.7.0
    moves them slightly, and 9 final policies here score -0.07 points on average there (sd 0.44).
  - >-
    Evaluation: there one deterministic episode for each of a task's 50 goals; here Meta-World's protocol, 50
    mean-action episodes a task, each reset drawing one of its 50 goals. Both count a task's episode a success once it succeeds at
    any step. Measured on 21 final policies here: one episode per goal gives -0.17 points on average
    against drawn goals (sd 0.71).
  - >-
    Actor: TOPPO's (unbounded=True, one output layer for every task) has an unsquashed mean and clipped
    actions, as SB3's, but one log-std per task, clamped to [-20, 2]; here the ten tasks share one
    action space, hence one head and one log-std (policy_kwargs log_std_per_task=True gives TOPPO's).
  - >-
    Initialisation: SB3's orthogonal initialisation here (gain sqrt 2, 0.01 on the action layer), torch's
    default there (ortho_init=False gives it).
  - >-
    Optimiser: Adam with eps 1e-8 there (Tianshou's AdamOptimizerFactory default), SB3 PPO's eps 1e-5
    here (policy_kwargs optimizer_kwargs=dict(eps=1e-8) gives TOPPO's); the same learning rate (3e-4) and
    betas (0.9, 0.999), one optimiser over actor and critic in both.
  - >-
    Hardware: GPU float32 there, CPU float32 here (one or two threads).
  - >-
    mtppo-vanilla sets TOPPO's vanilla values one by one (hyperparams/metaworld_mt10.yml's header names
    each value's source); mtppo-vanilla-lnc-popart adds TOPPO's LayerNorm critic and per-task PopArt
    but not its FairGrad critic or PCGrad actor, so it is not TOPPO. mtppo (Meta-World+'s settings with
    SB3's update, 64 x 64 tanh) and random-mlp (ten independent 64 x 64 PPO learners, a random task an
    iteration, 9.2 times MTPPO's optimiser steps) are not the published methods; their rows give scale only.
  - >-
    The published std's ddof is not stated; the test reads it as a sample std (were it ddof 0, the sample
    std would be 6.9 and 3.3, and the intervals slightly wider).
