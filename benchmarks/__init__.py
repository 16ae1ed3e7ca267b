"""Benchmarks: ``python -m benchmarks [NAME ...]`` runs every ``bench_*.py`` (or the named ones).

Each module has ``main(argv) -> int`` and writes its results under
``benchmarks/results/``.  Speed lives here, never in the tests.
"""
