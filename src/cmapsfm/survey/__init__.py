"""What a survey delivers beyond its models: the change between two surveys of one site.
Stands on the sparse models (:mod:`cmapsfm.sfm`) and the site plan (:mod:`cmapsfm.dense`)."""
