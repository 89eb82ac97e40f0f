# Underactuated inline, equal weights: the paper's agent found ~2 Hz upstream rotation; downstream grows.
env:
  actuation: underactuated
  arrangement: inline
reward:
  w_u: 0.5
  w_d: 0.5
plant:
  u_reduced: 7.0
