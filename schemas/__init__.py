"""Pydantic models and wire formats shared by every part of the rig.

This package imports nothing of ours: it is the contract the other packages agree on.
"""
