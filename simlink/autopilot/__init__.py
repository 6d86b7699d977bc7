"""Autopilot personalities (personality.py: the Protocol the vehicle calls, and the arming and mode bookkeeping
written once): PX4's commander (commander.py, its numbers px4.py) and ArduCopter's (ardupilot.py); the setpoint
rules, hold and land. Values only in px4.py; no module here imports the endpoint."""
