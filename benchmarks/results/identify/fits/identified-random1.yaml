plant:
  u_reduced: 6.715
  fn_up_hz: 1.186026
  fn_down_hz: 1.438962
  zeta_up: 0.000824
  zeta_down: 0.005153
  motor_tau_s: 0.090244
  motor_max_rpm_up: 596.461976
  motor_max_rpm_down: 420.345619
  motor_deadband: 0.028677
  rotation_forcing_cr: 0.303265
  magnus_k: 2.803748
  sensor_noise_std: 0.003462
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.328238
  probe: /work/exp/s22/B/probe-random1
