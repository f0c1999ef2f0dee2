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
#: one worker vs chunks recovered in parallel (tests/test_batch.py): a chunk starts from an
#: absolute acquisition instead of the previous frame's prediction, so its first frames sample
#: the same image from slightly different predicted sites; measured 2.4e-7 deg at most, 1e-13
#: a few frames on
CHUNK_VS_ONE_WORKER_DEG = 1e-5
