"""Motions: timed orientations (:mod:`~gridvision.motion.trajectory`), their errors against a truth
(:mod:`~gridvision.motion.evaluate`) and figures of both (:mod:`~gridvision.motion.plots`).

May import: core, rig, io.
"""
