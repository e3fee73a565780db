"""Helpers every layer may use: JSON-safe values and docstring parameter sections (no project imports)."""
