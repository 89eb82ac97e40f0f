description: >
  The paper's staggered curriculum (H/D = 1, U = 7, underactuated), as measured by the underactuated benchmark
  (docs/underactuated.md): stage 1 rewards mostly the downstream cylinder (w_u = 0.1, w_d = 0.9; the paper's 0 / 1
  left the upstream f_n resonance unpenalised, and some seeds trained inside it) for 200 episodes per env, stage 2
  both (w_u = 0.2, w_d = 0.8), warm-started from stage 1 at a third of the learning rate. For the rsl-rl trainers:
  AR(1) rollout noise with a 1 s correlation time, a tanh on the actor's mean (a mean driven far past -1 otherwise
  never comes back), an entropy bonus annealed from 0.01 to 0 over stage 1 and none in stage 2. Stage 2 trains on
  what a deployment meets: a quarter of the batch restarts every episode from the developed uncontrolled state, and
  episodes last 60 s (85 per env, 3.3 million env-steps, as many as stage 1), long enough for the downstream
  cylinder to settle.
base: underactuated_staggered
algo: ppo
overrides:
  env.num_envs: 64
  train.noise_tau_s: 1.0
  train.squash_mean: true
stages:
  - name: downstream_only
    overrides: {reward.w_u: 0.1, reward.w_d: 0.9, train.entropy_coef: 0.01, train.entropy_coef_end: 0.0}
    advance: {episodes: 200}
    carry: [actor, critic, optimizer]
  - name: both_weighted
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8, env.uncontrolled_fraction: 0.25, env.episode_steps: 600,
                train.entropy_coef: 0.0, train.learning_rate: 0.0003}
    advance: {episodes: 85}
    carry: [actor, critic, optimizer]
