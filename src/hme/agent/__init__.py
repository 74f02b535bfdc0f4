"""The autotelic agent: goal memory, semantic graph and planner, goal selection, competence."""
