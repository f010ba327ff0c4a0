"""Numba-free reference models, one per physical model (DESIGN section 0: the model tier)."""
