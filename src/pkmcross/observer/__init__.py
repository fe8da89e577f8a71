"""The assembly-mode observer (numpy) and its compiled twin."""
