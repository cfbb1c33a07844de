"""The colormap tournament: its schedule and scores, scoring candidates on image pairs, its
records and chart. Independent of :mod:`cmapsfm.sfm`."""
