# A twin: the device emulator running a rig whose springs and damping differ from the nominal surrogate's, as a
# re-assembled carriage would (free-decay figures a few per cent off). Train or deploy on it with --rig twin_stiff.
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
plant:
  fn_up_hz: 1.40               # nominal 1.35 (+3.7 %)
  fn_down_hz: 1.27             # nominal 1.31 (-3.1 %)
  zeta_up: 0.0015              # nominal 0.001 (+50 %)
  zeta_down: 0.002             # nominal 0.0025 (-20 %)
