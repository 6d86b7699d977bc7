"""What a run produced: metrics, reports, plots and bit-for-bit verification."""
