"""Perception primitives over a frozen checkpoint, the five task runners, baselines and the
evaluation harness that reproduces the paper's experiments on the sim rig."""
