"""A survey simulator: a reef plot with ground truth for every output.

A seafloor of several scales (a height field with rubble, coral heads and steep faces, a
wreck-like block if asked), textured from real photos, flown by a GoPro-like camera in
lawnmower strips, a transect or a spiral, seen through water by the revised underwater image
formation model, rendered on the CPU by Open3D's ray casting. ``stage.simulate`` writes the
frames (or a video) and the truth: the cameras (a COLMAP text model), the surface (a mesh and
a height map), the albedo from above and the markers' positions.
"""
