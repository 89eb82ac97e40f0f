description: >
  The main job (the README's first command): the paper's staggered task (H/D = 1, U = 7, underactuated, weights
  0.2 / 0.8, 60 s episodes), started from its robust classical law rather than from scratch: the law of
  curricula/laws/staggered_2stage_robust.json (python -m marl_viv.baseline --robust: the open-loop law with the best worst quarter over 32 randomised plants)
  is behaviour-cloned into an actor that also sees a clock at the law's frequency (obs.clock_hz), so the clone
  carries the law itself onto any plant; then PPO fine-tunes it across plants (env.randomise's default ranges, a
  pool of 512 sets) with a critic that also sees the plant's parameters (obs.critic_params), a small learning
  rate and noise (1e-4, std 0.15), a long horizon (gamma 0.998, lambda 0.98), the critic alone for the first 30
  updates; 150 updates (0.6 million env-steps). The stage ends with the better of the clone and the fine-tuned
  policy by the mean score over the robustness set R (keep_better, select: robust). Measured by python -m
  marl_viv.bench underactuated (benchmarks/results/underactuated.md). The paper's two-stage curriculum from
  scratch (0.1 / 0.9, then 0.2 / 0.8) is staggered_2stage_scratch; its policies are fragile off the nominal plant.
  The stage keeps the name of the paper's last stage.
base: underactuated_staggered
algo: ppo
overrides:
  env.num_envs: 64
  env.uncontrolled_fraction: 0.25
  env.randomise.redraw: episode
  env.randomised_pool: 512
  obs.critic_params: true
  train.noise_tau_s: 1.0
  train.imitate_law: staggered_2stage_robust
  obs.clock_hz: 0.5046
  train.squash_mean: true
  train.critic_warmup: 30
  train.init_std: 0.15
  train.learning_rate: 0.0001
  train.gamma: 0.998
  train.lam: 0.98
  reward.w_rate: 0.05
stages:
  - name: both_weighted
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8, env.episode_steps: 600}
    advance: {budget: 150}
    keep_better: true
    select: robust
