plant:
  u_reduced: 6.657
  fn_up_hz: 1.369937
  fn_down_hz: 1.403052
  zeta_up: 0.00245
  zeta_down: 0.001683
  motor_tau_s: 0.047059
  motor_max_rpm_up: 429.318875
  motor_max_rpm_down: 384.983779
  motor_deadband: 0.045684
  rotation_forcing_cr: 0.138041
  magnus_k: 2.157912
  sensor_noise_std: 0.002208
fit:
  verdict: good fit
  reasons: []
  notes:
  - 'rotation_forcing_cr = 0.138 at the low end of its search range (x0.455 to x2.2
    of 0.3): 20 % past the bound changes the loss''s chi-square sum by -1.59 (data
    that push it out lower it by 9 or more): the bound does not bind'
  loss: 4.383685
  probe: probe-random2
