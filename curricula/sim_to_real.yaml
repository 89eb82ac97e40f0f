description: >
  Sim-to-real for the fully actuated case (inline, U = 7, both motors, equal weights): pre-train on a
  domain-randomised surrogate (a pool of pre-warmed plants with the model's uncertainty ranges), then fine-tune on
  the rig, warm-started from it. The rig stage is one env that is never reset, one PPO update per 256-step episode
  (as the paper's protocol), every update inside the rig's hold, a crash-safe checkpoint after each; --resume works
  across the switch. On the rig the policy is refined, not explored again: its exploration is capped at a standard
  deviation of 0.1 (train.std_cap_end). Pre-train on an identified surrogate instead with --plant RUN/identified.yaml (python -m
  marl_viv.identify); --rig NAME trains the rig stage on another rig (a twin in rigs/, or a serial port).
base: fully_actuated
algo: ppo
overrides:
  env.num_envs: 64
stages:
  - name: randomised
    overrides: {env.reset_plant: randomised}
    advance: {metric: delta_downstream, threshold: 0.9, patience: 3, max_episodes: 100}
  - name: rig
    rig: emulator
    overrides: {train.num_steps_per_env: 256, train.learning_rate: 0.0003, train.init_std: 0.1, train.std_cap_end: 0.1}
    advance: {metric: delta_downstream, threshold: 0.9, patience: 2, max_episodes: 20}
