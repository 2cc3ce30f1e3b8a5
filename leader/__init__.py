"""The leader role: own-ellipse computation and inter-group knowledge (see role.py)."""
