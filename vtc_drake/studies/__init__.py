"""Studies: the paper's experiments, their claims, ``vtc reproduce`` and sweeps."""
