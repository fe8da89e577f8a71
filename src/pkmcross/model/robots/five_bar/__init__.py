"""The planar five-bar (paper sec. 4)."""
