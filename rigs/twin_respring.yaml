# A twin: the device emulator running a rig whose downstream carriage was re-fitted with a stiffer spring set
# (f_n down +20 %, its damping +40 %), as a lab re-tuning its rig, or a model calibrated on another rig, would have.
# It lies outside the fully actuated nominal policy's margin (python -m marl_viv.bench robustness: f_n down +20 %
# costs it 70 to 140 points). Train or deploy on it with --rig twin_respring.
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
  fn_down_hz: 1.57             # nominal 1.31 (+20 %: springs 44 % stiffer)
  zeta_down: 0.0035            # nominal 0.0025 (+40 %)
