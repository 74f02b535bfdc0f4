"""Environments: Fetch Manipulate (MuJoCo, N blocks) and point mazes."""
