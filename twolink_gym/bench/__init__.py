"""Benchmarks shipped with the package.

:mod:`twolink_gym.bench.speed` is the speed benchmark behind ``twolink bench`` (and
``benchmarks/bench_speed.py``); :mod:`twolink_gym.bench.common` holds the timing and
machine-load helpers the scripts in ``benchmarks/`` share.
"""
