"""Output: figures and meshcat scenes (live and recorded)."""
