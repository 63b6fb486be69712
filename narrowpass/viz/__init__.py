"""Figures of scenes, plans and the difficulty of scene sets (matplotlib)."""
