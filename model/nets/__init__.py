"""model.nets."""
