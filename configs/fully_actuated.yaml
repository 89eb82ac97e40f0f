# Fully actuated, inline (H/D = 0), U = 7: both motors, equal weights (the paper's first case: 96.2 / 94.4 %).
env:
  actuation: fully_actuated
  arrangement: inline
reward:
  w_u: 0.5
  w_d: 0.5
  window: 5
plant:
  u_reduced: 7.0
