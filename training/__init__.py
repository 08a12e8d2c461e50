"""Training: encoders, losses, rotation network, trainer core and the checkpoint registry.

Imports only ``schemas`` (and, later, ``dataset``); ``api`` uses :mod:`training.registry` only.
"""
