"""Benchmarks: speed, memory and quality figures, printed (never asserted in tests). ``make bench``."""
