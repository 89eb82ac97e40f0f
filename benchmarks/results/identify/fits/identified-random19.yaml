plant:
  u_reduced: 6.985
  fn_up_hz: 1.531067
  fn_down_hz: 1.285006
  zeta_up: 0.000395
  zeta_down: 0.002329
  motor_tau_s: 0.106287
  motor_max_rpm_up: 602.847546
  motor_max_rpm_down: 412.496276
  motor_deadband: 0.021786
  rotation_forcing_cr: 0.183378
  magnus_k: 2.550071
  sensor_noise_std: 0.004695
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.172983
  probe: /work/exp/s22/R/probe-random19
