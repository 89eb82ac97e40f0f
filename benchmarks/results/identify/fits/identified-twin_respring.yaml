plant:
  u_reduced: 7.0
  fn_up_hz: 1.349962
  fn_down_hz: 1.570104
  zeta_up: 0.000995
  zeta_down: 0.00349
  motor_tau_s: 0.072941
  motor_max_rpm_up: 602.465326
  motor_max_rpm_down: 400.840382
  motor_deadband: 0.026531
  rotation_forcing_cr: 0.312287
  magnus_k: 2.003776
  sensor_noise_std: 0.002003
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.495741
  probe: probe-twin_respring
