"""Experiments built on the simulation: the paper's cases, batches, campaigns, the observer study, the kernels' warm-up."""
