plant:
  u_reduced: 6.988
  fn_up_hz: 1.269973
  fn_down_hz: 1.146089
  zeta_up: 0.000697
  zeta_down: 0.003352
  motor_tau_s: 0.055712
  motor_max_rpm_up: 498.292667
  motor_max_rpm_down: 306.463776
  motor_deadband: 0.0
  rotation_forcing_cr: 0.219405
  magnus_k: 1.73082
  sensor_noise_std: 0.006048
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.527315
  probe: /work/exp/s22/R/probe-random18
