"""Visualization of what runs and cycles recorded (never imported by the controllers)."""
