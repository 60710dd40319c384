"""Figures (matplotlib) of cycles and runs."""
