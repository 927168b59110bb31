"""Scoring change maps: average precision at the cell, region and point level, and bootstrap intervals."""
