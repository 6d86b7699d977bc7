"""The vehicle's MAVLink endpoint: the sans-IO vehicle, its telemetry, parameters, identity and framing."""
