plant:
  u_reduced: 6.692
  fn_up_hz: 1.337502
  fn_down_hz: 1.257474
  zeta_up: 0.001718
  zeta_down: 0.006135
  motor_tau_s: 0.047665
  motor_max_rpm_up: 640.057925
  motor_max_rpm_down: 366.47882
  motor_deadband: 0.0
  rotation_forcing_cr: 0.228492
  magnus_k: 2.050975
  sensor_noise_std: 0.004011
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 1.803029
  probe: /work/exp/s22/A/probe-random9
