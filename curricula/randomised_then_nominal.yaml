description: >
  Beyond the paper: pre-train the staggered underactuated controller on a domain-randomised surrogate (a pool of
  pre-warmed plants with the spec's ranges: f_n, zeta, motor lag and gain, deadband, U +- 0.3, lift, Magnus,
  rotation forcing, convection speed, cancellation, sensor noise), then fine-tune on the nominal plant (or, with
  a rig profile in the last stage, on the rig).
base: underactuated_staggered
algo: ppo
overrides:
  env.num_envs: 64
stages:
  - name: randomised
    overrides: {env.reset_plant: randomised, reward.w_u: 0.0, reward.w_d: 1.0}
    advance: {episodes: 200}
  - name: nominal
    overrides: {env.reset_plant: never, reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {metric: delta_downstream, threshold: 0.85, patience: 5, max_episodes: 200}
