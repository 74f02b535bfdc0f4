"""Experiments: configs, presets, sweeps and reports."""
