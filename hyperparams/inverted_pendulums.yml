# A continuous task set with different observation sizes: InvertedPendulum-v5 (4 values, Box(1)
# actions) + InvertedDoublePendulum-v5 (9 values, Box(1)), padded onto 9 inputs. One PPO setting
# serves both, from rl-zoo3's entries for the two envs (rl_zoo3/hyperparams/ppo.yml,
# InvertedPendulum-v2 and InvertedDoublePendulum-v2):
#   n_steps 128, n_epochs 10, max_grad_norm 0.5, vf_coef 0.7: InvertedDoublePendulum's;
#   gamma 0.99, gae_lambda 0.9: between the two entries (0.999 / 0.98, 0.9 / 0.8);
#   learning_rate 2e-4: between 2.2e-4 and 1.55e-4; clip 0.2, batch 256: between theirs;
#   normalize: both entries'; net_arch [64, 64] tanh: SB3's MlpPolicy default, which both use.
# Budget: rl-zoo3 trains each for 1e6 steps; here 1e6 in all.

erp-bpnn: &base
  envs: [InvertedPendulum-v5, InvertedDoublePendulum-v5]
  n_envs: 8
  normalize: true
  policy: 'BPNNPolicy'
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"
  n_episodes: null
  n_timesteps: 1000000
  n_steps: 128
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: 0.0002
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.7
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

mtppo:
  <<: *base
  policy: 'SharedMlpPolicy'
  jumpstart_iterations: 0
