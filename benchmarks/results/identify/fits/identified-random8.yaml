plant:
  u_reduced: 6.907
  fn_up_hz: 1.437025
  fn_down_hz: 1.214019
  zeta_up: 0.001723
  zeta_down: 0.006612
  motor_tau_s: 0.048641
  motor_max_rpm_up: 575.103395
  motor_max_rpm_down: 369.872062
  motor_deadband: 0.027209
  rotation_forcing_cr: 0.217184
  magnus_k: 1.217208
  sensor_noise_std: 0.003501
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.205347
  probe: /work/exp/s22/R/probe-random8
