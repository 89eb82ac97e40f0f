plant:
  fn_up_hz: 1.350015
  fn_down_hz: 1.310043
  zeta_up: 0.000987
  zeta_down: 0.002479
  motor_tau_s: 0.074828
  motor_max_rpm_up: 604.312288
  motor_max_rpm_down: 402.900295
  motor_deadband: 0.024669
  rotation_forcing_cr: 0.371434
  magnus_k: 1.51704
  sensor_noise_std: 0.004029
fit:
  verdict: poor fit
  reasons:
  - 'loss 8.41 > 5 (a good fit ends below 1): the model does not reproduce frequency
    (RMS z-score 4.86), step_y_mean (RMS z-score 3.39), spin_y_mean (RMS z-score 2.13)'
  notes: []
  loss: 8.41255
  probe: /work/exp/s23/ident/probe-twin_flow
