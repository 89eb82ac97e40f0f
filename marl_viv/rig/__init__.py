"""The physical rig: serial link, device emulator, the safe 10 Hz loop (RigPlant) and rig training."""
