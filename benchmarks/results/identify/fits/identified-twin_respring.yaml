plant:
  fn_up_hz: 1.350017
  fn_down_hz: 1.570025
  zeta_up: 0.000993
  zeta_down: 0.003512
  motor_tau_s: 0.072944
  motor_max_rpm_up: 602.452013
  motor_max_rpm_down: 400.861775
  motor_deadband: 0.0
  rotation_forcing_cr: 0.313124
  magnus_k: 2.027311
  sensor_noise_std: 0.002003
fit:
  verdict: good fit
  reasons: []
  notes: []
  loss: 0.483328
  probe: /work/exp/s23/ident/probe-twin_respring
