plant:
  u_reduced: 7.305
  fn_up_hz: 1.336964
  fn_down_hz: 1.449985
  zeta_up: 0.000861
  zeta_down: 0.000979
  motor_tau_s: 0.118342
  motor_max_rpm_up: 539.063979
  motor_max_rpm_down: 409.349258
  motor_deadband: 0.04434
  rotation_forcing_cr: 0.136365
  magnus_k: 1.27545
  sensor_noise_std: 0.003219
fit:
  verdict: poor fit
  reasons:
  - 'rotation_forcing_cr = 0.1364 at the low end of its search range (x0.455 to x2.2
    of 0.3): 20 % past the bound lowers the loss''s chi-square sum by 45.9: the rig
    lies outside the prior'
  notes: []
  loss: 2.693205
  probe: probe-random11
