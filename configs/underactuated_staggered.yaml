# Underactuated staggered (H/D = 1), 0.2 / 0.8 from scratch: the paper reports no convergence (use a curriculum).
env:
  actuation: underactuated
  arrangement: staggered
reward:
  w_u: 0.2
  w_d: 0.8
plant:
  u_reduced: 7.0
