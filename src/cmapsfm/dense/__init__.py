"""Dense reconstruction on the CPU from the main sparse model and the original images:
undistortion, plane sweep and PatchMatch, fusion, the Poisson mesh."""
