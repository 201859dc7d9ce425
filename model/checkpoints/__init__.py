"""Bundled default checkpoints (package data)."""
