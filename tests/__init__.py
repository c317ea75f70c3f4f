"""The test suite as a package: helpers import as ``tests.<folder>.<module>``, never as top-level names a
user's working directory could shadow (or that would shadow its modules)."""
