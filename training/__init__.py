"""graspfield training package: dataset synthesis, trainer, evaluation."""
