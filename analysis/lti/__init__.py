"""Linear time-invariant tools: LMIs, realisations, passivity, stability, Z-width.

This layer imports nothing of vtc_drake: it works on state-space models and transfer
functions of any origin.
"""
