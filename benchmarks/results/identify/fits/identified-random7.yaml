plant:
  u_reduced: 6.85
  fn_up_hz: 1.150022
  fn_down_hz: 1.133885
  zeta_up: 0.0009
  zeta_down: 0.00561
  motor_tau_s: 0.062742
  motor_max_rpm_up: 619.340852
  motor_max_rpm_down: 385.903244
  motor_deadband: 0.027174
  rotation_forcing_cr: 0.136413
  magnus_k: 1.428471
  sensor_noise_std: 0.006911
fit:
  verdict: good fit
  reasons: []
  notes:
  - 'rotation_forcing_cr = 0.1364 at the low end of its search range (x0.455 to x2.2
    of 0.3): 20 % past the bound changes the loss''s chi-square sum by -0.0084 (data
    that push it out lower it by 9 or more): the bound does not bind'
  loss: 0.258594
  probe: /work/exp/s22/R/probe-random7
