"""Networks around the shells: the in-memory UDP loop and the link impairments."""
