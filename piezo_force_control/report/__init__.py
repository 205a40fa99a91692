"""Plots (PNG, matplotlib Agg) and short Markdown summaries for people to look at."""
