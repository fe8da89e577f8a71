"""The five-bar with a passive dyad (an LPJTS singularity)."""
