description: The paper's underactuated inline run with downstream-weighted reward (0.2 / 0.8), one stage.
base: underactuated_inline_asym
algo: ppo
overrides:
  env.num_envs: 64
stages:
  - name: asym
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {episodes: 200}
