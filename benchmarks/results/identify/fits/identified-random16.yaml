plant:
  u_reduced: 7.205
  fn_up_hz: 1.504969
  fn_down_hz: 1.433931
  zeta_up: 0.000369
  zeta_down: 0.003667
  motor_tau_s: 0.059431
  motor_max_rpm_up: 478.466011
  motor_max_rpm_down: 308.335336
  motor_deadband: 0.022554
  rotation_forcing_cr: 0.332789
  magnus_k: 2.604944
  sensor_noise_std: 0.003295
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.6428
  probe: /work/exp/s22/R/probe-random16
