"""Figures and animations (matplotlib, imported lazily by the commands)."""
