"""The landing deck's rig: rig file (config), kinematics, limits, drive interface with the CiA 402
backend (canopen on python-can), the rig with its safety (rig.rig), streamed profiles (stream,
profile) and the functions behind the `rig` commands (app). See docs/rig.md."""
