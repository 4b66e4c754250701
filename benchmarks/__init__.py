"""Benchmarks: each ``bench_<area>.py`` module has ``main(quick: bool) -> dict``.

Run all with ``make bench`` (``python -m benchmarks``) or one with
``python -m benchmarks scoring``. Every benchmark measures a baseline in the same
run and reports a ratio; absolute times on shared machines are noise.
"""
