"""Features and matches into the COLMAP database: cameras from the originals, SIFT on a
variant's pixels, which pairs to match (sequential, retrieval, loops), matching and verification,
the view graph they make, and the per-image choice of variant. Knows nothing of mapping."""
