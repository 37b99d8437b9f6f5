"""Measurement campaigns over whole runs (docs/security.md)."""
