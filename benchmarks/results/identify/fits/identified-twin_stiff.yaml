plant:
  fn_up_hz: 1.400036
  fn_down_hz: 1.270014
  zeta_up: 0.001499
  zeta_down: 0.001993
  motor_tau_s: 0.072529
  motor_max_rpm_up: 600.854814
  motor_max_rpm_down: 400.444295
  motor_deadband: 0.0
  rotation_forcing_cr: 0.29343
  magnus_k: 2.020478
  sensor_noise_std: 0.001982
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.339958
  probe: /work/exp/s23/ident/probe-twin_stiff
