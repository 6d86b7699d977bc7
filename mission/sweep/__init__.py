"""Sweeps of many missions: the sweep file, the job engine, the runner (local or Dask) and the table."""
