"""The one episode loop, training, evaluation, checkpoints and the run directory."""
