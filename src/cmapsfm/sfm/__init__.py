"""Sparse Structure-from-Motion of one variant: cameras from the originals, features, matching,
mapping, the view graph, repairs and merges, the per-image choice, the report and ground
truth. Independent of :mod:`cmapsfm.select`."""
