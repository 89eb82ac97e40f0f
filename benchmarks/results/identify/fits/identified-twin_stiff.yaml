plant:
  u_reduced: 7.0
  fn_up_hz: 1.400036
  fn_down_hz: 1.270014
  zeta_up: 0.001499
  zeta_down: 0.001993
  motor_tau_s: 0.072516
  motor_max_rpm_up: 600.808406
  motor_max_rpm_down: 400.407207
  motor_deadband: 0.0
  rotation_forcing_cr: 0.293573
  magnus_k: 1.997609
  sensor_noise_std: 0.001982
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.305812
  probe: probe-twin_stiff
