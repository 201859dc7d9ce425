"""model.hand."""
