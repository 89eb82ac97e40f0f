plant:
  fn_up_hz: 1.349996
  fn_down_hz: 1.310061
  zeta_up: 0.000994
  zeta_down: 0.002505
  motor_tau_s: 0.103638
  motor_max_rpm_up: 542.052764
  motor_max_rpm_down: 361.49284
  motor_deadband: 0.021573
  rotation_forcing_cr: 0.26028
  magnus_k: 1.966249
  sensor_noise_std: 0.001957
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.50896
  probe: /work/exp/s23/ident/probe-twin_slow_motor
