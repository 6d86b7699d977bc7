"""simlink: a MAVLink 2 software-in-the-loop quadrotor simulator with PX4 semantics (OFFBOARD attitude mode)."""
