plant:
  fn_up_hz: 1.336979
  fn_down_hz: 1.449975
  zeta_up: 0.000865
  zeta_down: 0.000979
  motor_tau_s: 0.114834
  motor_max_rpm_up: 534.927378
  motor_max_rpm_down: 417.434809
  motor_deadband: 0.0
  rotation_forcing_cr: 0.136364
  magnus_k: 1.294034
  sensor_noise_std: 0.003219
fit:
  verdict: good fit
  reasons: []
  notes:
  - 'rotation_forcing_cr = 0.1364 at the low end of its search range (x0.455 to x2.2
    of 0.3): 20 % past the bound changes the loss''s chi-square sum by -0.559 (data
    that push it out lower it by 9 or more): the bound does not bind'
  loss: 3.394165
  probe: /work/exp/s22/A/probe-random11
