"""Missions: the TOML spec, the launcher of simulator + companions, metrics, plots and the `rendezvous` CLI."""
