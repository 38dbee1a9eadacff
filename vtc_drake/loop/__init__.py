"""The loop as a Drake diagram: the builder, the guarded simulation and its logs."""
