plant:
  u_reduced: 7.0
  fn_up_hz: 1.349996
  fn_down_hz: 1.310061
  zeta_up: 0.000994
  zeta_down: 0.002505
  motor_tau_s: 0.103652
  motor_max_rpm_up: 542.158818
  motor_max_rpm_down: 361.495511
  motor_deadband: 0.0
  rotation_forcing_cr: 0.261894
  magnus_k: 1.969237
  sensor_noise_std: 0.001957
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.509188
  probe: probe-twin_slow_motor
