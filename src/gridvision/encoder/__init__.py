"""The absolute encoder: frames -> features -> pose.  Windowed extraction of alpha/beta line points
and nodes (:mod:`~gridvision.encoder.extract`), identification and acquisition
(:mod:`~gridvision.encoder.identify`), the solvers and the patent's closed forms
(:mod:`~gridvision.encoder.solvers`, :mod:`~gridvision.encoder.patent`), the judge of ``ok``
(:mod:`~gridvision.encoder.judge`), the staged tracker (:mod:`~gridvision.encoder.tracking`),
the sequence driver (:mod:`~gridvision.encoder.sequence`), batch recovery of a folder
(:mod:`~gridvision.encoder.batch`) and the photometric refinement
(:mod:`~gridvision.encoder.refine`), which fits the pixels against the rig's expected image
(the renderer's forward model: the one import of ``render``).

May import: core, rig, io, motion, render.
"""
