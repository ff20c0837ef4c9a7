"""Validation studies and what they need beyond the fit: an independent renderer."""
