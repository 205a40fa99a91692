"""Benchmarks: each bench_*.py module has ``run() -> dict``; ``piezo-force bench`` runs them."""
