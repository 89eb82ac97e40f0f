description: >
  The paper's staggered curriculum (H/D = 1, U = 7, underactuated): stage 1 rewards only the downstream cylinder
  (w_u = 0, w_d = 1), stage 2 both (w_u = 0.2, w_d = 0.8), warm-started from stage 1; 200 episodes per stage
  (per env: with sb3_ppo's single env, exactly the paper's protocol).
base: underactuated_staggered
algo: ppo
overrides:
  env.num_envs: 64
stages:
  - name: downstream_only
    overrides: {reward.w_u: 0.0, reward.w_d: 1.0}
    advance: {episodes: 200}
    carry: [actor, critic, optimizer]
  - name: both_weighted
    overrides: {reward.w_u: 0.2, reward.w_d: 0.8}
    advance: {episodes: 200}
    carry: [actor, critic, optimizer]
