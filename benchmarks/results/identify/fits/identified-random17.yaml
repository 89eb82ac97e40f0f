plant:
  u_reduced: 7.305
  fn_up_hz: 1.283963
  fn_down_hz: 1.310134
  zeta_up: 0.000533
  zeta_down: 0.005331
  motor_tau_s: 0.132414
  motor_max_rpm_up: 474.470267
  motor_max_rpm_down: 390.847482
  motor_deadband: 0.0
  rotation_forcing_cr: 0.317036
  magnus_k: 2.576274
  sensor_noise_std: 0.003934
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.577776
  probe: /work/exp/s22/R/probe-random17
