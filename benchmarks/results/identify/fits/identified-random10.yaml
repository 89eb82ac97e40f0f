plant:
  u_reduced: 6.677
  fn_up_hz: 1.369994
  fn_down_hz: 1.259039
  zeta_up: 0.000471
  zeta_down: 0.002785
  motor_tau_s: 0.077694
  motor_max_rpm_up: 466.249583
  motor_max_rpm_down: 311.498332
  motor_deadband: 0.0
  rotation_forcing_cr: 0.308287
  magnus_k: 1.247462
  sensor_noise_std: 0.00682
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.28939
  probe: /work/exp/s22/A/probe-random10
