"""simlink: a MAVLink 2 software-in-the-loop quadrotor simulator, PX4 semantics (OFFBOARD attitude)."""
