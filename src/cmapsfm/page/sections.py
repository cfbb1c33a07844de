"""The sections of ``report.html``, in page order; each returns ``None`` when its stage did
not run. Everything shown is read from the workspace: the report, the selection record, the
database, the models and the dense outputs."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core import atomic
from ..core.executor import Executor
from ..core.options import EnhanceOptions, ReportOptions
from ..core.ply import read_cloud, vertex_count
from ..core.workspace import Workspace
from ..dense.stereo import read_colmap_array
from ..image.imageio import read_image
from ..image.sift import extractor, match, resize_long_side, verified_matches
from ..image.variants import variant_gray
from ..match.matching import verified_points
from ..match.viewgraph import capture_order, inliers_between, model_of
from ..model.frame import frame_of
from ..model.report import Report, detail_rows, load_report
from ..select.selection import read_tournaments
from . import charts, image_panels, viewer
from .html import Section, esc, paragraph, picture, table
from .scene import Scene, scene_of


@dataclass
class Sources:
    """What the sections read, loaded once."""

    ws: Workspace
    opts: ReportOptions
    enhance_opts: EnhanceOptions
    report: Report | None
    selection: dict
    names: list[str]
    links: dict[tuple[str, str], int]
    models: list
    executor: Executor | None = None  # the run's pool, for the SIFT counts; None: this process
    _scenes: dict[int, Scene] = field(default_factory=dict, init=False, repr=False)
    _clouds: dict[Path, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, init=False,
                                                                 repr=False)

    def scene(self, k: int = 0) -> Scene:
        """Model ``k`` as arrays, read once for every section that draws it."""
        if k not in self._scenes:
            self._scenes[k] = scene_of(self.models[k], k)
        return self._scenes[k]

    def cloud(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        """A PLY's points and colours (grey where uncoloured), read once for every section."""
        if path not in self._clouds:
            self._clouds[path] = read_cloud(path, grey=90)
        return self._clouds[path]

    def map(self, fn: Callable[[Any], Any], items: list) -> list:
        """``[fn(item) for item in items]``, on the executor when there is one."""
        if self.executor is None:
            return [fn(item) for item in items]
        out: list = [None] * len(items)
        for outcome in self.executor.map(fn, items):
            out[outcome.index] = outcome.get()
        return out

    @property
    def order(self) -> list[str]:
        return capture_order(self.names)

    def samples(self, names: list[str] | None = None) -> list[str]:
        """``opts.samples`` names spread evenly through ``names`` (capture order)."""
        names = self.order if names is None else names
        k = min(self.opts.samples, len(names))
        if not k:
            return []
        return [names[i] for i in np.linspace(0, len(names) - 1, k).round().astype(int)]


def verdict(src: Sources) -> Section | None:
    r = src.report
    if r is None:
        return None
    whole = r.whole
    # The times are in the Cost section alone: one total, not three.
    body = [f'<p class="verdict {"good" if whole else "bad"}">{esc(r.verdict(timed=False))}</p>']
    body += [paragraph(f"Checked: {r.checked}")] if r.checked else []
    body += [paragraph(f"Warning: {w}", "bad") for w in r.warnings]
    body += [paragraph(f"Split: {d}", "bad") for d in r.diagnosis]
    body += [paragraph(f"Left out: {name}: {why}", "bad") for name, why in r.unreadable.items()]
    if r.selection:
        body.append(paragraph(f"Selection: {r.selection['verdict']}"))
    rows = [("features from", r.variant), ("images", r.images),
            ("registered (largest model)", r.registered_images), ("models", len(r.models)),
            ("points", r.points3D), ("mean track length", r.mean_track_length),
            ("mean reprojection error (px)", r.mean_reprojection_error),
            ("features per image*", r.features_per_image),
            ("verified image pairs", r.verified_pairs), ("inlier matches", r.inlier_matches)]
    rows += detail_rows(r)
    if r.dense_points is not None:
        rows.append(("dense points", r.dense_points))
    body.append(table(("measure", "value"), rows))
    body.append(paragraph("* COLMAP stores a keypoint once per orientation it finds, so "
                          "features per image may pass --max-features.", "note"))
    return Section("verdict", "Verdict", "".join(body))


def enhancement(src: Sources) -> Section | None:
    if not (src.ws.enhanced_dir.is_dir() or src.selection) or not src.names:
        return None
    variant = src.report.variant if src.report else (src.selection.get("winner") or "enhanced")
    note = "used" if src.report else "the selection's winner"
    body = []
    samples = src.samples()
    tiles = [image_panels.variant_tiles(read_image(src.ws.input_path(name)), variant,
                                        src.enhance_opts) for name in samples]
    counts = iter(src.map(image_panels.keypoint_count,
                          [rgb for strip in tiles for _, rgb in strip]))
    for name, strip_tiles in zip(samples, tiles, strict=True):
        strip = image_panels.labelled_strip(strip_tiles, [next(counts) for _ in strip_tiles],
                                            variant, note=note)
        body.append(picture(image_panels.jpeg(strip), f"{name}: original, enhanced, {variant}",
                            mime="image/jpeg", caption=name))
    body.append(paragraph(
        f"Keypoints counted on each tile with pycolmap's SIFT at {image_panels.COUNT_SIZE} px "
        "(first octave 0), as 'cmapsfm colormap preview' counts them; the model's own "
        "features are in the verdict's table.", "note"))
    return Section("enhancement", "Enhancement", "".join(body))


def selection(src: Sources) -> Section | None:
    record = src.selection
    if not record:
        return None
    body = [paragraph(record.get("verdict", ""))]
    chart = src.ws.selection_file("tournament.png")
    if chart.exists():
        body.append(picture(chart.read_bytes(), "the tournament, round by round",
                            caption="Left: each candidate's score on each round's pair as a "
                            "percentage of the best score on that pair, averaged over the "
                            "rounds it played; a line ends where the candidate was dropped. "
                            "Right: the ranking."))
    ranking = record.get("ranking", [])
    if record.get("repeats"):
        agree = record["repeats"]
        body.append(paragraph(f"{agree['tournaments']} tournaments: "
                              f"{agree['most_frequent_winner']} won {agree['agreement']:.0%} "
                              "of them."))
        body.append(table(("candidate", "first places", "top 4", "mean place"),
                          [(r["name"], r["score"], r.get("top4", ""), r.get("mean_place", ""))
                           for r in ranking]))
    else:
        against = _against_winner(src.ws, record.get("winner"))
        body.append(table(
            ("candidate", f"total ({record.get('score', 'inliers')})", "rounds played",
             f"% of {record.get('winner')} over the rounds both played"),
            [(r["name"], r["score"], *against.get(r["name"], ("", ""))) for r in ranking]))
    seconds = record.get("seconds")
    if seconds is not None:
        body.append(paragraph(f"{record.get('images', '?')} images, {seconds:.0f} s.", "note"))
    return Section("selection", "Selection", "".join(body))


def view_graph(src: Sources) -> Section | None:
    if src.report is None or len(src.names) < 2:
        return None
    order = src.order
    inliers = [inliers_between(src.links, a, b) for a, b in zip(order, order[1:])]
    weakest = [tuple(w["images"]) for w in src.report.view_graph["consecutive"]["weakest"]]
    where = model_of(src.models)
    body = [picture(charts.link_bars(order, inliers, where, weakest),
                    "verified inliers between consecutive images",
                    caption="Verified inliers between each image and the next in capture "
                    "order (log scale), coloured by the model holding both. Weakest: " +
                    "; ".join(f"{a} - {b}: {inliers_between(src.links, a, b)}"
                              for a, b in weakest) + ".")]
    body.append(picture(charts.pair_matrix(order, src.links), "pair matrix",
                        caption="Every verified pair, in capture order.", width=620))
    parts = [(f"model {k}", m.num_reg_images(), m.num_points3D())
             for k, m in enumerate(src.models)]
    missing = [n for n in order if n not in where]
    if missing:
        parts.append(("not registered", len(missing), 0))
    body.append(paragraph(f"The match graph has {src.report.view_graph['components']} "
                          "connected part(s)."))
    body.append(table(("part", "images", "points"), parts))
    return Section("view-graph", "View graph", "".join(body))


def model(src: Sources) -> Section | None:
    if not src.models:
        return None
    body = []
    for k, rec in enumerate(src.models[:3]):
        scene = src.scene(k)
        body.append(picture(
            charts.cloud_views(scene.points, scene.colours, scene.frame(),
                               cameras=scene.cameras, max_points=src.opts.max_points),
            f"model {k} from above and from the side",
            caption=f"Model {k}: {rec.num_reg_images()} cameras (arrows: viewing direction), "
                    f"{rec.num_points3D():,} points in their colours (at most "
                    f"{src.opts.max_points:,} drawn)."))
    if len(src.models) > 3:
        body.append(paragraph(f"{len(src.models) - 3} smaller model(s) not drawn."))
    where = model_of(src.models)
    missing = [n for n in src.order if n not in where]
    if missing:
        thumbs = "".join(picture(image_panels.jpeg(image_panels.fit_width(
            resize_long_side(read_image(src.ws.input_path(n)), 400), 160)), n,
            mime="image/jpeg", caption=n) for n in missing[:24])
        body.append(paragraph(f"{len(missing)} image(s) not registered"
                              f"{' (first 24 shown)' if len(missing) > 24 else ''}:"))
        body.append(f'<div class="cols">{thumbs}</div>')
    return Section("model", "The model", "".join(body))


def model_3d(src: Sources) -> Section | None:
    if not src.models:
        return None
    rec = src.models[0]
    weakest = src.report.view_graph["consecutive"]["weakest"] if src.report else []
    fused = src.ws.dense_paths.fused
    dense = src.cloud(fused) if fused.exists() else None
    data = viewer.payload(rec, src.scene(0), max_points=src.opts.max_points,
                          weakest=tuple(weakest[0]["images"]) if weakest else None, dense=dense)
    shown = data["clouds"]["sparse"]["count"]
    caption = (f"Model 0: {rec.num_reg_images()} cameras"
               + (" (the weakest link's two in red)" if weakest else "")
               + f", {shown:,} of its {rec.num_points3D():,} points"
               + (f"; the dense cloud ({data['clouds']['dense']['count']:,} of "
                  f"{len(dense[0]):,} points) by its button" if dense is not None else "")
               + ". Drag to turn, wheel to zoom, right-drag to pan.")
    return Section("model-3d", "The model, in 3D", viewer.viewer_html(data, caption))


def true_scale(src: Sources) -> Section | None:
    record = atomic.read_json(src.ws.scale_report)
    if not record:
        return None
    body = [paragraph(f"The model is in metres: {record['total_factor']:.6g} metres per unit "
                      f"of the model as mapped, measured by {esc(record['method'])}"
                      + (f"; {record['pending']} still to be scaled (rerun "
                         "<code>cmapsfm scale</code>)" if record.get("pending") else "") + ".")]
    if record.get("markers"):
        body.append(paragraph(
            f"{record['lengths']} marker sides; after scaling they spread by "
            f"{100 * record['residual']:.2f}% (one standard deviation of the sides over the "
            "marker size): how far a length measured in this model can be trusted."))
        body.append(table(("marker", "views", "sides (m)"), [
            (m, v["views"], ", ".join(f"{s:.4f}" for s in v["sides_m"]))
            for m, v in sorted(record["markers"].items(), key=lambda kv: int(kv[0]))],
            numeric_from=1))
    if record.get("control"):
        body.append(_control_points(record["control"]))
    return Section("scale", "True scale", "".join(body))


def _control_points(control: dict) -> str:
    """The fit onto the control points: the check points' RMSE, then every point's error."""
    check = control.get("check_rmse_m")
    lead = paragraph(
        f"Fitted onto the control points: {1000 * control['control_rmse_m']:.1f} mm RMSE at "
        "the control points; " + (
            f"<b>{1000 * check['total']:.1f} mm at {check['points']} check point(s)</b> left "
            f"out of the fit (x {1000 * check['x']:.1f}, y {1000 * check['y']:.1f}, z "
            f"{1000 * check['z']:.1f} mm): the survey's accuracy." if check else
            "no check points, so no independent accuracy (mark some with check=1)."))
    estimate = control.get("estimated_error_m")
    if estimate:
        model = (f"{1000 * estimate['model']:.1f} mm the model's own" if estimate["model"] else
                 "the model's own not resolved below the stated accuracy")
        lead += paragraph(
            f"Less what the points' stated accuracy explains, the survey's error at the "
            f"{estimate['at']} is about <b>{1000 * estimate['total']:.1f} mm</b>: "
            f"{1000 * estimate['from_control_accuracy']:.1f} mm from the control points' "
            f"accuracy carried through the fit, {model}. The check points' RMSE holds their "
            "own survey noise as well, which is not the model's.")
    rows = [(pid, p["use"], *([f"{1000 * e:.1f}" for e in p["error_m"]] if "error_m" in p
                              else ["", "", ""])) for pid, p in control["points"].items()]
    return lead + table(("point", "use", "x error (mm)", "y error (mm)", "z error (mm)"), rows,
                        numeric_from=2)


def weakest_link(src: Sources) -> Section | None:
    r = src.report
    if r is None or not r.view_graph["consecutive"]["weakest"]:
        return None
    a, b = r.view_graph["consecutive"]["weakest"][0]["images"]
    body = [paragraph(f"The weakest link in capture order: {a} and {b}.")]
    panels = [_link_panel(src, src.ws.database_path, a, b, f"'{r.variant}' (this model)")]
    if r.variant != "original":
        database = _originals_database(src.ws)
        if database:
            panels.append(_link_panel(src, database, a, b, "'original' (its database)"))
        else:  # both found now at one size: a model's count beside a smaller image's misleads
            panels = [_fresh_link_panel(src, a, b, v) for v in (r.variant, "original")]
    body.append("".join(panels))
    return Section("weakest-link", "The weakest link, shown", "".join(body))


def repairs(src: Sources) -> Section | None:
    r = src.report
    if r is None or not r.repair:
        return None

    def state(s: dict) -> str:
        return (f"{' + '.join(str(m) for m in s['models']) or 'none'} "
                f"({s.get('main_points3D', '?')} points)")

    rows = [(a.method, ", ".join(a.where[:3]) + ("..." if len(a.where) > 3 else ""),
             state(a.before), state(a.after), "kept" if a.kept else "rolled back", a.why,
             a.seconds) for a in r.repair]
    return Section("repairs", "Repairs", table(
        ("repair", "where", "models before", "models after", "result", "why", "seconds"),
        rows, numeric_from=6))


def dense(src: Sources) -> Section | None:
    d = src.ws.dense_paths
    if not d.fused.exists():
        return None
    count = vertex_count(d.fused)
    scene = src.scene(0) if src.models else None
    body = [paragraph(f"{count:,} dense points in {d.fused.name}.")]
    for path, what in ((d.fused, "fused point cloud"), (d.mesh, "mesh vertices")):
        if not path.exists():
            continue
        xyz, rgb = src.cloud(path)
        frame = scene.frame() if scene else frame_of(xyz, np.zeros((0, 3)),
                                                            np.zeros((0, 3)))
        body.append(picture(charts.cloud_views(
            xyz, rgb, frame, cameras=scene.cameras if scene else [],
            max_points=src.opts.max_points),
            f"{what} from above and from the side",
            caption=f"{path.name}: {len(xyz):,} {what.split()[-1]}, at most "
                    f"{src.opts.max_points:,} drawn."))
    def depth_of(name: str) -> Path | None:
        for kind in ("geometric", "photometric"):
            if d.depth_map(name, kind).exists():
                return d.depth_map(name, kind)
        return None

    thumbs = [picture(image_panels.jpeg(image_panels.depth_picture(
                          read_colmap_array(depth_of(n)))),
                      f"depth map of {n}", mime="image/jpeg", caption=n)
              for n in src.samples([n for n in src.order if depth_of(n)])]
    if thumbs:
        body.append(f'<div class="cols">{"".join(thumbs)}</div>')
        body.append(paragraph("Depth maps: near is warm, far is cool, black has no depth.",
                              "note"))
    return Section("dense", "Dense", "".join(body))


def textured_mesh(src: Sources) -> Section | None:
    d = src.ws.dense_paths
    record = atomic.read_json(d.texture_report)
    if not record or not d.texture_preview.exists():
        return None
    size = record["texture_size"]
    return Section("textured-mesh", "Textured mesh", picture(
        image_panels.jpeg(read_image(d.texture_preview)),
        "the textured mesh rendered from a camera, beside that camera's photo",
        mime="image/jpeg",
        caption=f"Left: the textured mesh seen from {esc(record['preview_view'])}'s camera; "
                "right: that undistorted photo.") + paragraph(
        f"{record['faces']:,} faces in {record['charts']:,} charts on one {size:,} x {size:,} "
        f"texture, painted from {record['views']:,} views ({100 * record['covered']:.0f}% of "
        "the charts' texels seen by one). <code>dense/textured/mesh.obj</code> (with its MTL "
        "and PNG) opens in Blender and MeshLab, <code>mesh.glb</code> on Sketchfab and in any "
        "glTF viewer."))


def site_plan(src: Sources) -> Section | None:
    record = atomic.read_json(src.ws.ortho_file("ortho.json"))
    if not record or not src.ws.ortho_file("preview.png").exists():
        return None
    w, h = record["size"]
    pictures = "".join(picture(image_panels.jpeg(resize_long_side(read_image(
        src.ws.ortho_file(name)), 1200)), what, mime="image/jpeg", caption=what)
        for name, what in (("orthomosaic.png", "orthomosaic"),
                           ("preview.png", "height, shaded (scale bar lower left)")))
    return Section("site-plan", "Site plan", f'<div class="cols">{pictures}</div>' + paragraph(
        f"From above, looking down the model's up: {w:,} x {h:,} cells of "
        f"{record['gsd']:.4g} {esc(record['units'])} from {record['points']:,} "
        f"{esc(record['source'])} points, {100 * record['coverage']:.0f}% covered; heights "
        f"{record['height_range'][0]:.3g} to {record['height_range'][1]:.3g}. "
        "<code>ortho/orthomosaic.tif</code> and <code>ortho/height.tif</code> (Cloud-Optimized "
        "GeoTIFFs, heights in float) open in QGIS, ArcGIS and GDAL."))


def change_since(src: Sources) -> Section | None:
    paths = src.ws.change_paths()
    record = atomic.read_json(paths.report)
    if not record or not paths.picture.exists():
        return None
    reg, unit = record["registration"], record["units"]
    cubic = "m³" if unit == "m" else "cubic model units"
    rows = [(r["kind"] + (" (at the edge)" if r.get("at_edge") else ""),
             f"{abs(r['volume']):.4g}", f"{r['area']:.3g}", f"{r['peak']:.3g}",
             f"{r['plan_xy'][0]:.3f}, {r['plan_xy'][1]:.3f}") for r in record["regions"]]
    shown = picture(image_panels.jpeg(resize_long_side(read_image(paths.picture), 1200)),
                    "height difference", mime="image/jpeg",
                    caption="red: gained, blue: lost, over the first survey's relief")
    return Section("change", "Change since the first survey", shown + paragraph(
        f"Against <code>{esc(reg['first'])}</code>, registered by {esc(reg['method'])} "
        f"({reg['used']:,} of {reg['candidates']:,} correspondences, {reg['rms_gsd']:.2f} "
        f"ground pixels rms). Compared: {100 * record['first_compared']:.0f}% of the first "
        f"survey's plan and {100 * record['second_compared']:.0f}% of this one's; the rest is "
        f"not covered by both. Level of detection {record['threshold']:.3g} {esc(unit)} (the "
        f"difference's spread {record['spread']:.3g}); unchanged ground differs by "
        f"{record['median_unchanged']:+.3g} in the median. Gained {record['gained']:.4g} "
        f"{cubic}, lost {record['lost']:.4g}.") + (table(
            ("change", f"volume ({cubic})", f"area ({esc(unit)}²)", "largest difference",
             "plan x, y"), rows) if rows else paragraph("No change over the level.")) +
        paragraph("<code>change/difference.tif</code> (a GeoTIFF in the first survey's plan "
                  "frame) opens in QGIS beside its <code>ortho/height.tif</code>.", "note"))


def cost(src: Sources) -> Section | None:
    stages = _stages(src)
    if not stages:
        return None
    rows = [(k, v.get("seconds"), v.get("cpu_seconds"), v.get("peak_memory_mb"))
            for k, v in stages.items()]
    return Section("cost", "Cost", picture(charts.cost_bars(stages), "cost per stage") +
                   table(("stage", "seconds", "CPU seconds", "peak memory (MB)"), rows) +
                   paragraph(f"Total: {_total_seconds(src):.1f} s, every stage above (the "
                             "build the originals check made beside the kept one included).",
                             "note"))


def next_steps(src: Sources) -> Section | None:
    if src.report is None:
        return None
    items = []
    if not src.ws.dense_paths.fused.exists():
        items.append("<code>cmapsfm dense -w WS</code> makes a dense point cloud "
                     "(<code>--mesh</code>: a mesh; <code>--texture</code>: a textured one) "
                     "from the original images.")
    if not src.ws.scale_report.exists():
        items.append("<code>cmapsfm scale -w WS --markers 4X4_50 --marker-size 0.10</code> (or "
                     "<code>--distance IMG:X,Y IMG:X,Y METRES</code>) puts the model in "
                     "metres.")
    items += ["<code>cmapsfm export -w WS --format colmap|nerfstudio|ply|obj|glb</code> "
              "writes the model for COLMAP's GUI, 3D Gaussian Splatting, nerfstudio or MeshLab, "
              "or the textured mesh for Blender and Sketchfab.",
              "COLMAP's GUI opens <code>sparse/0</code> (File &gt; Import model, images from "
              "the input folder); MeshLab opens <code>sparse/0/points3D.ply</code>."]
    return Section("next", "Next", "<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>")


SECTIONS = (verdict, enhancement, selection, view_graph, model, model_3d, true_scale,
            weakest_link, repairs, dense, textured_mesh, site_plan, change_since, cost,
            next_steps)


# -- helpers -------------------------------------------------------------------------------------
def _stages(src: Sources) -> dict[str, dict]:
    out: dict[str, dict] = {}
    if src.selection.get("seconds") is not None:
        out["select-colormap"] = {"seconds": src.selection["seconds"],
                                  "cpu_seconds": None, "peak_memory_mb": None}
    if src.report is not None:
        out.update(_build_stages(src.report))
        for variant in src.ws.checked_variants() if src.report.checked else []:
            checked = load_report(src.ws.checked_models(variant))
            out.update(_build_stages(checked, "checked") if checked else {})
        out.update({f"dense: {k}": v for k, v in (src.report.dense or {}).get("stages",
                                                                             {}).items()})
    return out


def _build_stages(report: Report, note: str = "") -> dict[str, dict]:
    """A build's stages as every call spent on them, named with its variant (the kept build's
    and the one the originals check made share the stage names)."""
    label = f"{report.variant}, {note}" if note else report.variant
    return {f"{stage} ({label})": cost for stage, cost in (report.spent or report.stages).items()}


def _against_winner(ws: Workspace, winner: str | None) -> dict[str, tuple[int, str]]:
    """``{candidate: (rounds played, its count as a % of the winner's over the rounds both
    played)}`` from the first tournament, as its verdict counts them
    (:meth:`~cmapsfm.select.tournament.Tournament.head_to_head`)."""
    tournaments = read_tournaments(ws)
    if not tournaments or winner is None:
        return {}
    first, out = tournaments[0], {}
    for c in first.candidates:
        own, winners, _ = first.head_to_head(c, winner)
        out[c] = (sum(c in r.scores for r in first.rounds),
                  f"{100 * own / winners:.1f}" if winners else "")
    return out


def _total_seconds(src: Sources) -> float:
    return sum(float(v.get("seconds") or 0) for v in _stages(src).values())


def _originals_database(ws: Workspace) -> Path | None:
    for paths in (ws.checked_models("original"), ws.models("original")):
        if paths.database_path.exists():
            return paths.database_path
    return None


def _link_panel(src: Sources, database: Path, a: str, b: str, label: str) -> str:
    xy_a, xy_b = verified_points(database, a, b)
    img = image_panels.matches_picture(read_image(src.ws.input_path(a)),
                                       read_image(src.ws.input_path(b)), xy_a, xy_b,
                                       title=f"{label}: {len(xy_a):,} verified matches")
    return picture(image_panels.jpeg(img), f"matches {a} - {b}", mime="image/jpeg",
                   caption=f"Features from {label}, drawn on the original images.")


def _fresh_link_panel(src: Sources, a: str, b: str, variant: str) -> str:
    """``variant``'s matches across the link, found now at the page's counting size."""
    imgs = [read_image(src.ws.input_path(n)) for n in (a, b)]
    small = [resize_long_side(i, image_panels.COUNT_SIZE) for i in imgs]
    sift = extractor(first_octave=0)
    feats = [sift.extract(variant_gray(s, variant, src.enhance_opts)) for s in small]
    pairs = verified_matches(feats[0], feats[1], match(feats[0], feats[1]),
                             small[0].shape[1::-1], small[1].shape[1::-1])
    scale = [i.shape[1] / s.shape[1] for i, s in zip(imgs, small)]
    xy_a = feats[0].xy[pairs[:, 0]] * scale[0]
    xy_b = feats[1].xy[pairs[:, 1]] * scale[1]
    img = image_panels.matches_picture(imgs[0], imgs[1], xy_a, xy_b,
                                       title=f"'{variant}': {len(xy_a):,} verified matches")
    return picture(image_panels.jpeg(img), f"{variant} matches {a} - {b}", mime="image/jpeg",
                   caption=f"Features from '{variant}', found now at {image_panels.COUNT_SIZE} "
                           "px for both panels (this workspace has no originals' database).")
