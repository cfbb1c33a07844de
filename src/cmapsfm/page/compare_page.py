"""``reports/compare.html``: the compared variants side by side, one column each."""

from __future__ import annotations

from pathlib import Path

from ..core import atomic
from ..core.options import ReportOptions
from ..core.workspace import Workspace
from ..match.viewgraph import capture_order, inliers_between, model_of, read_links
from ..model.sparse import read_models
from . import charts
from .html import Section, document, esc, paragraph, picture, table
from .scene import scene_of

_SHOWN = (("registered_images", "registered images"), ("models", "models"),
          ("points3D", "points"), ("mean_track_length", "mean track length"),
          ("mean_reprojection_error", "reprojection error (px)"),
          ("features_per_image", "features per image"), ("inlier_matches", "inlier matches"),
          ("weakest_consecutive_link", "weakest consecutive link"),
          ("centre_error_median", "centre error, median"), ("seconds", "seconds"))


def compare_page(ws: Workspace, rows: list[dict], verdict: str,
                 opts: ReportOptions | None = None) -> Path:
    """Write ``ws.compare_html``: ``verdict``, then per row of ``compare``'s table its
    numbers, its view-graph bars and its model from above."""
    opts = opts or ReportOptions()
    columns = []
    for row in rows:
        label = row["variant"]
        parts = [f"<h3>{esc(label)}</h3>",
                 table(("measure", "value"), [(name, row[key]) for key, name in _SHOWN
                                              if row.get(key) is not None])]
        paths = ws.models(label)
        if paths.database_path.exists():
            names, links = read_links(paths.database_path)
            models = read_models(paths) if paths.has_model(0) else []
            order = capture_order(names)
            if len(order) >= 2:
                parts.append(picture(charts.link_bars(
                    order, [inliers_between(links, a, b) for a, b in zip(order, order[1:])],
                    model_of(models), []), f"{label}: consecutive links"))
            if models:
                scene = scene_of(models[0])
                parts.append(picture(charts.cloud_views(
                    scene.points, scene.colours, scene.frame(), cameras=scene.cameras,
                    max_points=opts.max_points), f"{label}: the largest model"))
        columns.append(f"<div>{''.join(parts)}</div>")
    body = paragraph(verdict, "verdict") + f'<div class="cols">{"".join(columns)}</div>'
    atomic.write_text(ws.compare_html, document(
        "cmapsfm compare", f"{ws.source} -> {ws.root}",
        [Section("variants", "Variants side by side", body)]))
    return ws.compare_html
