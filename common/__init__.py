"""Helpers every layer may use: JSON-safe values, docstring parameter sections, parameter checks (no project imports)."""
