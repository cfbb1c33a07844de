"""Time and fidelity of the textured mesh (``dense --texture``), one run per setting.

On the ray-cast scene: its exact surface painted from six views, rendered from a seventh it
never saw; PSNR of that rendering against the true image. With ``--workspace WS`` (a workspace
after ``cmapsfm dense --mesh``), the real mesh is textured too, in a copy of its dense
folder, against the dense stage's own time for its cloud and mesh. Per setting: seconds of each
step (simplify, atlas, paint, write) and of the whole, charts, and the texels painted.

    python benchmarks/texture.py [--workspace WS] [--faces 50000 100000] [--sizes 2048]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from cmapsfm.core.options import DenseOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.survey.texture import render_textured, texture_mesh
from cmapsfm.testing import make_scene, scene_mesh

PAINTED, HELD_OUT = [-35, -20, -5, 15, 25, 35], 5.0


def _scene_workspace(root: Path) -> tuple[Workspace, object]:
    import trimesh

    images, model, _ = make_scene(root / "scene", angles=PAINTED)
    _, _, held = make_scene(root / "held", angles=[HELD_OUT])
    ws = Workspace.create(root / "ws", images)
    d = ws.dense_paths
    shutil.copytree(images, d.images)
    shutil.copytree(model, d.sparse)
    d.mesh.write_bytes(trimesh.Trimesh(*scene_mesh(cells=64), process=False)
                       .export(file_type="ply"))
    return ws, held[0]


def _held_out_psnr(result, held) -> float:
    import trimesh

    mesh = trimesh.load(result.obj, force="mesh", process=False)
    texture = np.asarray(mesh.visual.material.image.convert("RGB"))
    h, w = held.image.shape[:2]
    image, mask = render_textured(mesh.vertices, mesh.faces, mesh.visual.uv[mesh.faces],
                                  texture, held.K, np.hstack([held.R, held.t[:, None]]), w, h)
    mask &= held.depth > 0
    err = ((image - held.image.astype(np.float32)) ** 2)[mask].mean()
    return float(10 * np.log10(255 ** 2 / err))


def _row(name: str, ws: Workspace, faces: int, size: int, held=None) -> dict:
    start = time.perf_counter()
    result = texture_mesh(ws.dense_paths, DenseOptions(mesh=True, texture=True,
                                                       texture_faces=faces, texture_size=size))
    row = {"mesh": name, "faces": result.faces, "size": size, "charts": result.charts,
           "views": result.views, "covered": result.covered, **result.seconds,
           "total": time.perf_counter() - start}
    row["psnr"] = _held_out_psnr(result, held) if held is not None else None
    return row


def _dense_seconds(ws: Workspace) -> str:
    stages = json.loads(ws.models().report_json.read_text()).get("dense", {}).get("stages", {})
    return ", ".join(f"{k} {v['seconds']:.1f}" for k, v in stages.items()
                     if isinstance(v, dict) and "seconds" in v)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", type=Path)
    parser.add_argument("--faces", type=int, nargs="+", default=[50_000, 100_000])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2048])
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ws, held = _scene_workspace(Path(tmp))
        for size in args.sizes:
            rows.append(_row("ray-cast scene", ws, args.faces[0], size, held))
        if args.workspace:
            real = Workspace.open(args.workspace)
            print(f"dense stage of {args.workspace}: {_dense_seconds(real)} s")
            copy = Workspace.create(Path(tmp) / "real", real.source)
            shutil.copytree(real.dense_paths.root, copy.dense_paths.root)
            for faces in args.faces:
                for size in args.sizes:
                    rows.append(_row(str(args.workspace), copy, faces, size))
    print(f"{'mesh':<24}{'faces':>8}{'size':>6}{'charts':>7}{'views':>6}{'painted':>8}"
          f"{'simplify':>9}{'atlas':>7}{'paint':>7}{'write':>7}{'total s':>8}{'PSNR':>6}")
    for r in rows:
        psnr = f"{r['psnr']:.1f}" if r["psnr"] is not None else "-"
        print(f"{r['mesh'][-24:]:<24}{r['faces']:>8}{r['size']:>6}{r['charts']:>7}"
              f"{r['views']:>6}{r['covered']:>8.0%}{r['simplify']:>9.1f}{r['atlas']:>7.1f}"
              f"{r['paint']:>7.1f}{r['write']:>7.1f}{r['total']:>8.1f}{psnr:>6}")


if __name__ == "__main__":
    main()
