plant:
  u_reduced: 7.318
  fn_up_hz: 1.351957
  fn_down_hz: 1.490158
  zeta_up: 0.000508
  zeta_down: 0.001249
  motor_tau_s: 0.03605
  motor_max_rpm_up: 590.93627
  motor_max_rpm_down: 297.607708
  motor_deadband: 0.0
  rotation_forcing_cr: 0.41394
  magnus_k: 1.160359
  sensor_noise_std: 0.00305
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.402402
  probe: /work/exp/s22/R/probe-random14
