"""The companion's side of its vehicle link, pure: what it knows of the vehicle (`view`), how each autopilot is
spoken to (`dialect`: PX4 or ArduCopter), and how the vehicle is taken into offboard flight (`acquire`)."""
