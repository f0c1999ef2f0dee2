"""Every tolerance the tests use, with its reason."""

#: float64 round trips of rotation conversions: a few ulps of pi amplified by acos/atan2
ROUNDTRIP_RAD = 1e-9
#: round trips that pass through degrees text in CSV files (printed with 9-12 decimals)
CSV_ROUNDTRIP_RAD = 1e-8
#: node positions measured on rendered frames vs an independent pinhole projection (issue 2:
#: "to within 0.1 px")
NODE_PX = 0.1
#: exact vs pyrender mean absolute reflectance difference: edges of 3.4 px lines sampled by a
#: bilinear 8-bit texture on a 720-segment mesh differ by a few per cent of contrast at most
#: on edge pixels; the mean over a frame stays under 0.02 (measured ~0.008)
MESH_VS_EXACT_MEAN = 0.02
#: camera project/unproject round trip (float64)
PIXEL_ROUNDTRIP_PX = 1e-9
#: float32 fast path vs float64 general path of the exact renderer: float32 rounding of alpha
#: and beta (~2e-7 rad) times the coverage slope R1 / (2 * footprint) (~1000 per rad at the
#: default optics) is ~2e-4 per sample
FAST_VS_GENERAL = 1e-3
#: centre-line points measured on noise-free frames at the true pose: the node accuracy of the
#: renderer (~0.03 px) plus the centroid's own bias near the image border (issue 2's 0.1 px)
EXTRACT_PX = 0.1
#: issue 3's accuracy targets (deg): noise-free max per frame; realistic noise RMS and max;
#: the error above which an "ok" frame is a wrong answer that looks right
NOISE_FREE_MAX_DEG = 0.01
NOISY_RMS_DEG = 0.02
NOISY_MAX_DEG = 0.1
WRONG_OK_DEG = 0.5
#: patent closed forms vs least squares on noise-free frames: the closed forms use two nodes
#: per sensor (measured to ~0.03 px), the fit hundreds of points
PATENT_VS_LSQ_DEG = 0.02
#: the readout model's closed form vs the same frame clocked out row by row and pixel by pixel
#: in the test: up to 31,680 float64 additions, rounding ~ n eps ~ 1e-11 relative
CLOCK_SUM_REL = 1e-9
#: the default readout constants are calibrated (not derived) so that the quarter window reads
#: at the patent's 480 fps; the rounded 6.2 MHz pixel rate gives 482 fps, 0.4 % off
PATENT_QUARTER_FPS_REL = 0.02
#: one worker vs chunks recovered in parallel (tests/encoder/test_batch.py): a chunk starts from an
#: absolute acquisition instead of the previous frame's prediction, so its first frames sample
#: the same image from slightly different predicted sites; measured 2.4e-7 deg at most, 1e-13
#: a few frames on
CHUNK_VS_ONE_WORKER_DEG = 1e-5
#: ink across a rendered coded line (reflectance deficit x mm, tests/render/test_exact.py) vs the
#: line table's (background - shade) x width: bilinear samples of an anti-aliased 3.4 px box
#: line and the pinhole's first-order local scale, measured within 1.1 %; neighbouring code
#: levels differ by 16 % or more
CODE_INK_REL = 0.03
#: the incremental encoder on perfect counts (quantisation only): one count is 1 / 19.49 mm =
#: 0.039 deg at R = 75 mm, and d_phi_z divides the difference of two readouts by sin(theta) =
#: 0.37, so a few counts' worth (measured 0.096 deg on Table 2's single-axis groups, 0.107 deg
#: in so3 mode on the 10 s wander)
QUANTISATION_MAX_DEG = 0.2
#: fusion with exact absolute updates at 50 Hz (one in seven missing) against missed counts of
#: 0.5 count a cycle: the spin channel drifts ~12 deg/s between updates (d_phi_z divides by
#: R sin(theta) cos(gamma)), 0.24 deg in 20 ms, twice that over a missing update (measured
#: 0.37 deg max over the second half, 0.11 deg RMS)
FUSED_MAX_DEG = 0.6
FUSED_RMS_DEG = 0.2
#: the missed-count drift study's first 0.3 s against the hand-derived bias rate: the uniform
#: noise's spread (sigma 1.15 counts a readout) over 64 cycles is 7 % of the bias's sum, and the
#: shaft's 9 deg tilt changes eq. 11 by ~1 % (measured -8 % and -3 % for phi_X, phi_Y)
DRIFT_RATE_REL = 0.25
#: one sensor alone (the other's frame missing, or the patent-single rig): a turn about its own
#: optical axis is seen only through the field's perspective, 1-sigma ~0.0045 deg about it
#: (measured 0.007 deg at most with 30 DN noise on 12 bits)
SINGLE_SENSOR_MAX_DEG = 0.05
#: acquisition with no start on full frames of both sensors (2 DN noise, 0.7 px blur): every
#: visible line of both sensors goes into the fit (measured 0.001 deg at most for the shaft, the
#: spin modulo the grid's symmetry and coded grids); held to the noise-free target
FULL_FRAME_ACQUISITION_DEG = 0.01
#: RMS line-point residual of the fit on realistic frames (2 DN, 0.7 px blur), measured ~0.02
#: px; the bound is under a tenth of the 3.4 px line width
NOISY_RESIDUAL_PX = 0.3
#: reported 1-sigma per axis of a fit over hundreds of line points (0.05 px synthetic noise, or
#: 2 DN rendered noise): measured 0.0007 and 0.0005 deg; a tenth of the realistic max error
FIT_STD_DEG = 0.01
#: a frame shifted by 0.3 px (cubic spline) measured by the independent node finder of
#: tests/_geometry.py: the renderer's node accuracy (~0.03 px) plus the spline's smoothing
NODE_SHIFT_PX = 0.05
#: the combing test (tests/encoder/test_combing.py): each field's own fit lies within its
#: protection level (~0.02-0.03 deg on patent-dual, 2 DN, 0.7 px) of the pose it shows, so
#: the two fields' disagreement matches the motion between them to about the sum of the two
COMBING_FIELD_DEG = 0.05
#: the independent ray tracer against the exact renderer (tests/tools/test_raytrace.py): share
#: of the pixels an edge crosses, an upper bound for 3.4 px lines 4.4 mm apart (measured
#: 0.11-0.12 of a frame); line centroids per row and column, mean and RMS of the differences:
#: measured |mean| <= 0.002 px and RMS 0.002-0.012 px at 16 x 16 samples (point-sampled edges
#: against prefiltered ones); a 0.1 px shift gives a mean of 0.1 px
RAYTRACE_EDGE_SHARE = 0.25
RAYTRACE_CENTROID_MEAN_PX = 0.01
RAYTRACE_CENTROID_RMS_PX = 0.03
