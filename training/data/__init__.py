"""Synthetic ObMan-like dataset: objects, grasps, samples, renders."""
