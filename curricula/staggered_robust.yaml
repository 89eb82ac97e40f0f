description: >
  The paper's curriculum from scratch (staggered_2stage_scratch: H/D = 1, U = 7, underactuated, weights 0.1 / 0.9 then 0.2 / 0.8)
  trained across plants: every env draws new plant parameters at each episode start from env.randomise's default
  ranges (f_n and flow speed x0.88-1.12, damping x0.4-2.5, motor lag x0.8-2.5, top speeds x0.75-1.05, Magnus slope
  and rotation forcing x0.75-1.25, sensor noise x1-4; a pool of 512 sets), and an asymmetric critic that also sees
  those parameters (obs.critic_params) while the actor, and the exported policy, see only the paper's observation.
  Same budget as the main job (6.5 million env-steps). Measured over the robustness set R in docs/curricula.md.
base: underactuated_staggered
algo: ppo
overrides:
  env.num_envs: 64
  env.uncontrolled_fraction: 0.25
  env.randomise.redraw: episode
  env.randomised_pool: 512
  obs.critic_params: true
  reward.w_rate: 0.05
  train.noise_tau_s: 1.0
  train.squash_mean: true
stages:
  - name: downstream_only
    overrides: {reward.w_u: 0.1, reward.w_d: 0.9, train.entropy_coef: 0.01, train.entropy_coef_end: 0.0}
    advance: {episodes: 200}
    carry: [actor, critic, optimizer]
  - name: both_weighted
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8, env.episode_steps: 600, train.entropy_coef: 0.005,
                train.entropy_coef_end: 0.0, train.learning_rate: 0.0003}
    advance: {episodes: 85}
    carry: [actor, critic, optimizer]
