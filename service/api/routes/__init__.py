"""One module per resource: grasps, models, health, metrics."""
