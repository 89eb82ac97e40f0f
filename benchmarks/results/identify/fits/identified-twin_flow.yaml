plant:
  u_reduced: 7.3
  fn_up_hz: 1.349969
  fn_down_hz: 1.310018
  zeta_up: 0.000993
  zeta_down: 0.002503
  motor_tau_s: 0.074852
  motor_max_rpm_up: 604.460227
  motor_max_rpm_down: 402.997621
  motor_deadband: 0.0
  rotation_forcing_cr: 0.355862
  magnus_k: 1.427906
  sensor_noise_std: 0.004029
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 2.837225
  probe: probe-twin_flow
