"""Measurements on a run: the energy ledger, holds and fits."""
