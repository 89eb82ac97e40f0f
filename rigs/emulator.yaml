# The device emulator: the firmware rules of docs/protocol.md around the surrogate plant, on a
# pseudo-terminal, in real time. `--rig emulator` runs training through the whole real-time path (a dry run of a
# rig session on any laptop). Faults are injected through emulator_faults (rates) or the emulator's control channel.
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
