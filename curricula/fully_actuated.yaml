description: Fully actuated inline, equal weights, one stage that ends once Delta_d holds above 0.9.
base: fully_actuated
algo: ppo
stages:
  - name: both_motors
    overrides: {reward.w_u: 0.5, reward.w_d: 0.5}
    advance: {metric: delta_downstream, threshold: 0.9, patience: 5, max_episodes: 100}
