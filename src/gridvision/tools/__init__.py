"""What a user runs over the stages: the benchmark and its report (:mod:`~gridvision.tools.bench`,
:mod:`~gridvision.tools.report`), design sweeps and the cluster engine
(:mod:`~gridvision.tools.sweep`, :mod:`~gridvision.tools.cluster`), the hostile corpus
(:mod:`~gridvision.tools.hostile`), pose-file comparison (:mod:`~gridvision.tools.compare`),
inspection overlays (:mod:`~gridvision.tools.overlay`), the tracker against the physical limit
(:mod:`~gridvision.tools.limitbench`), an independent ray tracer to check the renderer against
(:mod:`~gridvision.tools.raytrace`), the demo, the kernel warm-up and the parameter reference
generator (:mod:`~gridvision.tools.paramdoc`).  Nothing below imports it.

May import: core, rig, io, motion, render, encoder, calibrate, incremental, live, limit, motor.
"""
