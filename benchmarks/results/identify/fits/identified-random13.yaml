plant:
  u_reduced: 7.223
  fn_up_hz: 1.315974
  fn_down_hz: 1.277026
  zeta_up: 0.001363
  zeta_down: 0.001746
  motor_tau_s: 0.046972
  motor_max_rpm_up: 478.441234
  motor_max_rpm_down: 360.37912
  motor_deadband: 0.0
  rotation_forcing_cr: 0.158164
  magnus_k: 2.859714
  sensor_noise_std: 0.003683
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.519297
  probe: /work/exp/s22/B/probe-random13
