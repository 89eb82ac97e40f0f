description: >
  The paper's staggered curriculum from scratch (the main job before it started from a robust law; H/D = 1, U = 7, underactuated), as measured by the underactuated benchmark
  (docs/curricula.md): stage 1 rewards mostly the downstream cylinder (w_u = 0.1, w_d = 0.9; the paper's 0 / 1
  left the upstream f_n resonance unpenalised, and some seeds trained inside it) for 200 episodes per env, stage 2
  both (w_u = 0.2, w_d = 0.8), warm-started from stage 1 at a third of the learning rate, 85 episodes of 60 s per
  env (3.3 million env-steps, as many as stage 1), long enough for the downstream cylinder to settle. Both stages:
  a small command-rate penalty (reward.w_rate = 0.05, which makes fast saturated switching, an upstream-only
  optimum, a poor one and leaves slow laws nearly free), and a quarter of the batch restarting every episode from
  the developed uncontrolled state, where a deployment starts. For the rsl-rl trainers: AR(1) rollout noise with a
  1 s correlation time, a tanh on the actor's mean (a mean driven far past -1 otherwise never comes back), and an
  entropy bonus annealed to 0 in each stage (from 0.01 in stage 1, from 0.005 in stage 2).
base: underactuated_staggered
algo: ppo
overrides:
  env.num_envs: 64
  env.uncontrolled_fraction: 0.25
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
