"""Analyses of parameter sets: the audit of physical limits."""
