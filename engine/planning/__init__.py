"""Flight planning."""
