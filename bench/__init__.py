"""The benchmarks (not tests): `python -m bench.run` (also `python bench/run.py`), `python -m bench.fleet`, ...

A package so its modules import each other by name (`bench.stack`, `bench.physics`), never through sys.path.
"""
