plant:
  fn_up_hz: 1.369958
  fn_down_hz: 1.403003
  zeta_up: 0.002422
  zeta_down: 0.001683
  motor_tau_s: 0.055841
  motor_max_rpm_up: 438.736842
  motor_max_rpm_down: 388.298252
  motor_deadband: 0.055979
  rotation_forcing_cr: 0.136387
  magnus_k: 1.990733
  sensor_noise_std: 0.002208
fit:
  verdict: good fit
  reasons: []
  notes:
  - 'rotation_forcing_cr = 0.1364 at the low end of its search range (x0.455 to x2.2
    of 0.3): 20 % past the bound changes the loss''s chi-square sum by -0.764 (data
    that push it out lower it by 9 or more): the bound does not bind'
  loss: 2.517833
  probe: /work/exp/s22/C/probe-random2
