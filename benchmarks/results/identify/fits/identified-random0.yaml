plant:
  u_reduced: 7.138
  fn_up_hz: 1.427015
  fn_down_hz: 1.144884
  zeta_up: 0.0018
  zeta_down: 0.006217
  motor_tau_s: 0.112875
  motor_max_rpm_up: 642.395232
  motor_max_rpm_down: 319.299869
  motor_deadband: 0.026868
  rotation_forcing_cr: 0.199603
  magnus_k: 1.225745
  sensor_noise_std: 0.004137
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.864821
  probe: /work/exp/s22/A/probe-random0
