plant:
  u_reduced: 7.029
  fn_up_hz: 1.155918
  fn_down_hz: 1.312107
  zeta_up: 0.000433
  zeta_down: 0.000897
  motor_tau_s: 0.040195
  motor_max_rpm_up: 466.75191
  motor_max_rpm_down: 384.99056
  motor_deadband: 0.042141
  rotation_forcing_cr: 0.303499
  magnus_k: 1.956104
  sensor_noise_std: 0.002461
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.145551
  probe: /work/exp/s22/R/probe-random6
