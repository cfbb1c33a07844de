"""What a survey delivers from its models: true scale and control points, the site plan
(orthomosaic and height map), the textured mesh, the field's formats (GeoTIFF, LAS/LAZ, COLMAP,
nerfstudio, PLY, OBJ, GLB), accuracy against a simulated survey's truth, and the change between
two surveys of one site. Stands on the model (:mod:`cmapsfm.model`) and dense
(:mod:`cmapsfm.dense`) wings."""
