# Underactuated inline, downstream-weighted (0.2 / 0.8): the paper's agent found a +-600 rpm sine at ~0.7 Hz (~70 / ~90 %).
env:
  actuation: underactuated
  arrangement: inline
reward:
  w_u: 0.2
  w_d: 0.8
plant:
  u_reduced: 7.0
