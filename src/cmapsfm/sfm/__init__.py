"""Sparse Structure-from-Motion of one variant from its features and matches: mapping
(incremental, global, clustered and merged), the rails a model must pass, the repairs of a split
model, the check against the originals, and the ``reconstruct`` stage that drives them."""
