"""Autopilot personalities: PX4's commander and ArduCopter's modes, the setpoint rules, hold and land."""
