"""Benchmarks: speed, memory and quality figures, printed (never asserted in tests). ``make bench``."""

# the commands beside the generator's sections, each a module with main(argv): python -m benchmarks NAME ...
COMMANDS = ("model", "learning", "maps", "states", "sensor", "unions", "boxes", "probe", "naming")
