plant:
  u_reduced: 7.016
  fn_up_hz: 1.214069
  fn_down_hz: 1.131215
  zeta_up: 0.000515
  zeta_down: 0.007193
  motor_tau_s: 0.125455
  motor_max_rpm_up: 563.460644
  motor_max_rpm_down: 432.337765
  motor_deadband: 0.023582
  rotation_forcing_cr: 0.231224
  magnus_k: 1.132521
  sensor_noise_std: 0.004666
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.604463
  probe: /work/exp/s22/R/probe-random3
