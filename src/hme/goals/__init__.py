"""Goal spaces of the social partner, evaluation classes, and the social partner itself."""
