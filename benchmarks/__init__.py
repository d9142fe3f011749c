"""Throughput benchmarks and peer comparisons (scripts, not timed tests)."""
