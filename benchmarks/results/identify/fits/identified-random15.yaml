plant:
  u_reduced: 7.008
  fn_up_hz: 1.438914
  fn_down_hz: 1.185932
  zeta_up: 0.000429
  zeta_down: 0.00129
  motor_tau_s: 0.083246
  motor_max_rpm_up: 643.247013
  motor_max_rpm_down: 305.358509
  motor_deadband: 0.0
  rotation_forcing_cr: 0.238303
  magnus_k: 1.025906
  sensor_noise_std: 0.006921
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.266706
  probe: /work/exp/s22/R/probe-random15
