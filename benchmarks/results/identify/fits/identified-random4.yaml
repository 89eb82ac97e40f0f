plant:
  u_reduced: 7.03
  fn_up_hz: 1.23099
  fn_down_hz: 1.228936
  zeta_up: 0.000615
  zeta_down: 0.00465
  motor_tau_s: 0.07578
  motor_max_rpm_up: 473.558181
  motor_max_rpm_down: 312.163211
  motor_deadband: 0.0
  rotation_forcing_cr: 0.401011
  magnus_k: 1.389476
  sensor_noise_std: 0.00204
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.312761
  probe: /work/exp/s22/R/probe-random4
