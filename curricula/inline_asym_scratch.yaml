description: >
  The paper's underactuated inline run from scratch (inline_asym before it started from a robust law) with downstream-weighted reward (0.2 / 0.8), one stage of 250 episodes per
  env on 64 batched envs (4.1 million env-steps). Exploration as found by the underactuated benchmark (docs in the
  README): AR(1) rollout noise with a 1 s correlation time, an entropy bonus annealed from 0.01 to 0 over the
  stage, and a quarter of the batch restarting each episode from the developed uncontrolled state, as the
  deterministic deployment does.
base: underactuated_inline_asym
algo: ppo
overrides:
  env.num_envs: 64
  env.uncontrolled_fraction: 0.25
  train.noise_tau_s: 1.0
  train.entropy_coef: 0.01
  train.entropy_coef_end: 0.0
stages:
  - name: asym
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {episodes: 250}
