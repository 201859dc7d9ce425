"""model.pipeline."""
