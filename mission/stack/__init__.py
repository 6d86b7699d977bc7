"""The full stack of processes: the launcher, how children start, signals, run directories, log tails."""
