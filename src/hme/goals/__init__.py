"""Goal spaces (the configurations a partner knows and how they connect) and evaluation classes."""

from hme.goals.evaluation import (
    CLASS_NAMES,
    GLOBAL_SCORE_CLASSES,
    class_counts,
    class_names,
    class_of,
    classify,
    count_by_class,
    evaluation_classes,
    global_score_classes,
    sample_goals,
)
from hme.goals.spaces import GoalSpace, cache_dir, generate_goal_space, goal_space_names, load_goal_space

__all__ = [
    "CLASS_NAMES",
    "GLOBAL_SCORE_CLASSES",
    "GoalSpace",
    "cache_dir",
    "class_counts",
    "class_names",
    "class_of",
    "classify",
    "count_by_class",
    "evaluation_classes",
    "generate_goal_space",
    "global_score_classes",
    "goal_space_names",
    "load_goal_space",
    "sample_goals",
]
