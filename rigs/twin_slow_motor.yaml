# A twin: the device emulator running a rig whose motors are slower, weaker and stickier than the nominal surrogate's,
# the paper's "~200 ms from command to full speed" read as two time constants (86 %), not three (95 %). Train or deploy
# on it with --rig twin_slow_motor; it differs from the surrogate as a real channel might (see docs/rig.md, Twins).
port: emulator
baud: 230400
device_id: 0x56495631
time_scale: 1.0
tlm_hz: 50
wdt_ms: 250
y_um_per_d: 17500.0
y_hard_um: 35000
pwm_max: 1.0
baseline_rms: [0.0, 0.0]     # 0: from the surrogate the emulator runs
emulator_faults:
  seed: 0
  flip_per_byte: 0.0
  drop_per_frame: 0.0
plant:                       # the emulator's plant: these plant.* keys instead of the task's
  motor_tau_s: 0.1             # nominal 0.07
  motor_max_rpm_up: 540.0      # nominal 600 (-10 %)
  motor_max_rpm_down: 360.0    # nominal 400 (-10 %)
  motor_deadband: 0.05         # nominal 0: brushed-motor friction
