"""Metropolis-Hastings analysis-by-synthesis (scalismo-faces' standard fitting pipeline)."""
