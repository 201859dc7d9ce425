"""model.metrics."""
