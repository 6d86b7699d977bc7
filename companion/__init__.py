"""Companion flight software: consensus rendezvous + translational feedback linearization over MAVLink.

Never imports `simlink` or `mission`: it must fly a real autopilot unchanged.
"""
