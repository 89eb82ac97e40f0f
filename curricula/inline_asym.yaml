description: >
  The paper's underactuated inline task with downstream-weighted reward (0.2 / 0.8), from its robust classical law: the law of
  curricula/laws/inline_asym_robust.json (python -m marl_viv.baseline --robust: the open-loop law with the best worst quarter over 32 randomised plants)
  is behaviour-cloned into an actor that also sees a clock at the law's frequency (obs.clock_hz), so the clone
  carries the law itself onto any plant; then PPO fine-tunes it across plants (env.randomise's default ranges, a
  pool of 512 sets) with a critic that also sees the plant's parameters (obs.critic_params), a small learning
  rate and noise (1e-4, std 0.15), a long horizon (gamma 0.998, lambda 0.98), the critic alone for the first 30
  updates; 150 updates (0.6 million env-steps). The stage ends with the better of the clone and the fine-tuned
  policy by the mean score over the robustness set R (keep_better, select: robust). Measured by python -m
  marl_viv.bench underactuated (benchmarks/results/underactuated.md). The recipe from scratch is
  inline_asym_scratch.
base: underactuated_inline_asym
algo: ppo
overrides:
  env.num_envs: 64
  env.uncontrolled_fraction: 0.25
  env.randomise.redraw: episode
  env.randomised_pool: 512
  obs.critic_params: true
  train.noise_tau_s: 1.0
  train.imitate_law: inline_asym_robust
  obs.clock_hz: 0.5225
  train.critic_warmup: 30
  train.init_std: 0.15
  train.learning_rate: 0.0001
  train.gamma: 0.998
  train.lam: 0.98
  reward.w_rate: 0.05
stages:
  - name: asym
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {budget: 150}
    keep_better: true
    select: robust
