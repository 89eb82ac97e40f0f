description: >
  The inline asymmetric recipe from scratch (inline_asym_scratch: inline, underactuated, weights 0.2 / 0.8, 250 episodes per env on 64
  envs, 4.1 million env-steps) trained across plants: every env draws new plant parameters at each episode start
  from env.randomise's default ranges (a pool of 512 sets), and an asymmetric critic that also sees those
  parameters (obs.critic_params) while the actor, and the exported policy, see only the paper's observation.
  Measured over the robustness set R in docs/curricula.md.
base: underactuated_inline_asym
algo: ppo
overrides:
  env.num_envs: 64
  env.uncontrolled_fraction: 0.25
  env.randomise.redraw: episode
  env.randomised_pool: 512
  obs.critic_params: true
  train.noise_tau_s: 1.0
  train.entropy_coef: 0.01
  train.entropy_coef_end: 0.0
stages:
  - name: asym
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {episodes: 250}
