"""The simulated rig (the default backend): procedural surface, renderers, world and backends.

Modules: ``procedural`` (seeded textures, polylines), ``surface`` (objects and their
composition), ``scenes`` (presets), ``camera`` and ``tactile`` (renderers), ``world``
(``SimWorld``: clock, true poses, nuisances, fault injection), ``timing`` (trapezoids),
``backends`` (the registry factories), ``preview`` and ``realism``.
"""
