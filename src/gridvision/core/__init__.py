"""Foundations every stage shares: frames and angle conventions
(:mod:`~gridvision.core.conventions`), frozen-dataclass TOML loading
(:mod:`~gridvision.core.config`), what the machine allows (:mod:`~gridvision.core.resources`),
the compiled inner loops of rendering and tracking (:mod:`~gridvision.core.kernels`) and the
version.

May import: nothing of gridvision (numpy, scipy, numba and the standard library only).
"""
