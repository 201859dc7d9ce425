"""model.geometry."""
