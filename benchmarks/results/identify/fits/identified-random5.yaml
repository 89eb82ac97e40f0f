plant:
  u_reduced: 6.839
  fn_up_hz: 1.227917
  fn_down_hz: 1.489813
  zeta_up: 0.000325
  zeta_down: 0.00105
  motor_tau_s: 0.067871
  motor_max_rpm_up: 609.075507
  motor_max_rpm_down: 360.55025
  motor_deadband: 0.000941
  rotation_forcing_cr: 0.296606
  magnus_k: 2.340669
  sensor_noise_std: 0.003214
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.690132
  probe: /work/exp/s22/R/probe-random5
