plant:
  u_reduced: 6.818
  fn_up_hz: 1.199019
  fn_down_hz: 1.334039
  zeta_up: 0.000655
  zeta_down: 0.002706
  motor_tau_s: 0.060183
  motor_max_rpm_up: 436.339437
  motor_max_rpm_down: 344.99936
  motor_deadband: 0.029938
  rotation_forcing_cr: 0.18602
  magnus_k: 1.695071
  sensor_noise_std: 0.002936
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.327215
  probe: /work/exp/s22/B/probe-random12
