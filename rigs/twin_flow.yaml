# A twin: the device emulator running a rig whose flow and rotation effects differ from the nominal surrogate's: a
# faster pump setting, a weaker Magnus lift, a stronger wake forcing by rotation, noisier laser sensors.
# Train or deploy on it with --rig twin_flow.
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
  u_reduced: 7.3               # nominal 7 (+4 % flow speed)
  magnus_k: 1.6                # nominal 2.0 (-20 %)
  rotation_forcing_cr: 0.36    # nominal 0.3 (+20 %)
  sensor_noise_std: 0.004      # nominal 0.002 [D]
