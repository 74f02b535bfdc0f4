"""Reinforcement-learning parts: networks, SAC, hindsight relabelling, replay, normaliser."""
