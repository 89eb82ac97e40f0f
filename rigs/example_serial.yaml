# A physical rig on a serial microcontroller (template: copy and fill in from your rig).
port: /dev/serial/by-id/usb-marl_viv_tandem_rig-if00   # anything serial.serial_for_url accepts
baud: 230400
device_id: 0x56495631          # the id the firmware reports in HELLO_ACK
time_scale: 1.0
control_period_s: 0.1
tlm_hz: 50
wdt_ms: 250
y_um_per_d: 17500.0            # laser calibration: micrometres per diameter (D = 17.5 mm)
y_offset_um: [0.0, 0.0]        # sensor zero offsets
pwm_scale: [1.0, 1.0]          # motor sign and scale
y_hard_um: 35000               # must equal the firmware's compiled hard limit
pwm_max: 1.0                   # must equal the firmware's compiled PWM clamp
baseline_rms: [0.46, 0.49]     # measured uncontrolled RMS of Y/D (motors off); replace with your rig's
