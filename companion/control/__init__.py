"""The companion's pure control: the rendezvous laws, the translational controller, the filters, one flight tick."""
