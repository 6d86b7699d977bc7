"""The simulated airframe: rigid-body dynamics, the attitude loop, drag and the plant that steps them."""
