"""Training: the loop, episode runners, evaluation, checkpoints, metrics."""
