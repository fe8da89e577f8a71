"""Core: input checks, errors, sign changes, the sensor model, small linear algebra and its compiled twin, the kernel cache, atomic file writing. Imports nothing of pkmcross above it."""
