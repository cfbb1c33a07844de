"""Pixels: reading and writing images as COLMAP sees them, the enhancement, the colormaps and
their tone curves, each variant's gray image, SIFT, and the per-image batch stages."""
