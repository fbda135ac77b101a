"""Benchmark programs: ``python -m bench.reflex``, ``python -m bench.trials``, ``python -m bench.success``."""
