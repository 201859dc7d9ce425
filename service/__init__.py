"""graspfield REST service (FastAPI)."""
