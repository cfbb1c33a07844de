"""Make the pictures in the docs from the code and from a real run.

    python docs/make_figures.py architecture          # docs/architecture.png, from the imports
    python docs/make_figures.py page WS               # docs/report-page.jpg: the top of WS's
                                                      # report.html in headless Chromium

The architecture picture is drawn from the package as it is: each wing's modules are listed
from its folder and an arrow is drawn only where grimp finds an import between two wings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cmapsfm  # noqa: F401  (zlib and OpenCV before pycolmap, before matplotlib writes PNG)

import matplotlib  # isort: skip

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  isort: skip
import numpy as np  # noqa: E402  isort: skip

DOCS = Path(__file__).resolve().parent
PACKAGE = Path(cmapsfm.__file__).resolve().parent

#: Where each wing sits (column, row; higher rows import lower ones) and what it holds.
WINGS = {
    "cli": (1.0, 7.0, "click commands made from the options"),
    "compare": (2.5, 6.75, "one model per variant, one row each"),
    "pipeline": (1.0, 6.0, "run(), auto, topN, the originals' guard"),
    "page": (-0.6, 5.45, "report.html, compare.html"),
    "survey": (2.75, 5.3, "what a survey delivers"),
    "sfm": (0.95, 3.8, "mapping, rails, repairs"),
    "dense": (3.4, 3.8, "undistort, sweep / PatchMatch, fusion, mesh"),
    "model": (1.8, 2.6, "a finished model and its measures"),
    "select": (-0.95, 3.3, "the tournament"),
    "match": (0.95, 1.5, "features, pairs, matches"),
    "video": (-0.95, 1.6, "keyframes of a video"),
    "simulate": (2.35, 1.5, "a reef survey and its truth"),
    "image": (0.95, 0.5, "pixels, variants, SIFT, batch stages"),
    "core": (0.95, -0.85, "the ground floor every wing stands on"),
}
#: What flows along an import, for the arrows that exist.
DATA = {("pipeline", "select"): "winner, ranking", ("pipeline", "sfm"): "variant, candidates",
        ("pipeline", "dense"): "options", ("pipeline", "page"): "the workspace",
        ("match", "image"): "features of the variant",
        ("select", "image"): "features of each candidate", ("dense", "model"): "sparse/0, report",
        ("sfm", "match"): "the database", ("model", "match"): "pair counts, links",
        ("compare", "pipeline"): "topN", ("image", "core"): "paths, options, executor",
        ("cli", "pipeline"): "options", ("cli", "compare"): "options",
        ("pipeline", "video"): "frames/", ("video", "image"): "writes keyframes",
        ("simulate", "image"): "writes frames", ("survey", "simulate"): "the truth's files",
        ("survey", "dense"): "the mesh's steps", ("survey", "model"): "the models, their frame"}


def _modules(wing: str) -> list[str]:
    folder = PACKAGE / wing
    if folder.is_dir():
        return sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
    return [wing]


def _wing_imports() -> set[tuple[str, str]]:
    """Imports between wings, as grimp finds them, less those implied through another wing
    (cli imports everything, but mostly through the pipeline) unless data is named on them."""
    import grimp

    graph = grimp.build_graph("cmapsfm")
    edges = {(a, b) for a in WINGS for b in WINGS
             if a != b and graph.direct_import_exists(importer=f"cmapsfm.{a}",
                                                      imported=f"cmapsfm.{b}",
                                                      as_packages=True)}

    def reaches(a: str, b: str, seen: frozenset) -> bool:
        return any(c == b or (c not in seen and reaches(c, b, seen | {c}))
                   for x, c in edges if x == a)

    return {(a, b) for a, b in edges if (a, b) in DATA or
            not any(reaches(c, b, frozenset({a, c})) for x, c in edges if x == a and c != b)}


def architecture(path: Path) -> None:
    fig, ax = plt.subplots(figsize=(13, 11))
    ax.set_xlim(-1.5, 4.3)
    ax.set_ylim(-1.5, 7.4)
    ax.axis("off")
    box = {}
    for wing, (x, y, what) in WINGS.items():
        mods = _modules(wing)
        label = wing + "/" if (PACKAGE / wing).is_dir() else wing + ".py"
        text = f"{label}  ({len(mods)})\n{what}"
        if len(mods) > 1:
            rows = [", ".join(mods[i:i + 3]) for i in range(0, len(mods), 3)]
            text += "\n" + "\n".join(rows)
        box[wing] = ax.text(x, y, text, ha="center", va="center", fontsize=8.5,
                            family="monospace", zorder=3,
                            bbox={"boxstyle": "round,pad=0.5", "fc": "#eef3fa",
                                  "ec": "#3a6ea5"})
    fig.canvas.draw()  # lay the boxes out, so arrows can stop at their edges
    for a, b in sorted(_wing_imports()):
        (xa, ya), (xb, yb) = WINGS[a][:2], WINGS[b][:2]
        ax.annotate("", xy=(xb, yb), xytext=(xa, ya), zorder=2,
                    arrowprops={"arrowstyle": "-|>", "color": "#555", "lw": 1.2,
                                "patchA": box[a].get_bbox_patch(),
                                "patchB": box[b].get_bbox_patch()})
        if (a, b) in DATA:
            ax.text((xa + xb) / 2 + 0.04, (ya + yb) / 2, DATA[(a, b)], fontsize=8,
                    color="#8a3b12", ha="left", va="center", zorder=4)
    ax.set_title("cmapsfm's wings: an arrow points at what a wing imports (and what it gets "
                 "from it);\nimports implied through another wing are not drawn. The input "
                 "images are read only: features come from the variant's pixels,\ncameras, "
                 "colours and dense from the originals.", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def page(workspace: Path, path: Path, width: int = 900, top: int = 2250) -> None:
    """The top ``top`` pixels (at 1300 px wide) of a full-page screenshot of
    ``WS/reports/report.html`` in headless Chromium, scaled to ``width``."""
    import base64

    import cv2
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    html = workspace / "reports" / "report.html"
    if not html.exists():
        raise SystemExit(f"{html}: no page (run 'cmapsfm report -w {workspace}')")
    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1300,900"):
        opts.add_argument(arg)
    opts.binary_location = "/usr/bin/chromium"
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
    try:
        driver.get(html.resolve().as_uri())
        shot = driver.execute_cdp_cmd("Page.captureScreenshot",
                                      {"format": "png", "captureBeyondViewport": True})
    finally:
        driver.quit()
    img = cv2.imdecode(np.frombuffer(base64.b64decode(shot["data"]), np.uint8), cv2.IMREAD_COLOR)
    img = img[:top]
    img = cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1])),
                     interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 85])


def cli() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("architecture")
    sub.add_parser("page").add_argument("workspace", type=Path)
    args = parser.parse_args()
    if args.what == "architecture":
        out = DOCS / "architecture.png"
        architecture(out)
    else:
        out = DOCS / "report-page.jpg"
        page(args.workspace, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(cli())
