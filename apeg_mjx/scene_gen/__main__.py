"""python -m apeg_mjx.scene_gen: make a cluttered scene, or list the object catalog.

    python -m apeg_mjx.scene_gen --objects 20 --seed 0 --out DIR   # DIR/scene.xml, case.txt,
                                                                    # scene.png
    python -m apeg_mjx.scene_gen --case DIR/case.txt --out DIR2     # rebuild a scene from a
                                                                    # case file
    python -m apeg_mjx.scene_gen --catalog-json                     # the catalog as JSON
    python -m apeg_mjx.scene_gen --catalog MY_MESHES --objects 10 --out DIR   # a user's meshes
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from apeg_mjx.config import add_flags, cli_description, from_flags


def _parser() -> argparse.ArgumentParser:
    from apeg_mjx.scene_gen.scene import SceneConfig

    p = argparse.ArgumentParser(prog="python -m apeg_mjx.scene_gen",
                                description=cli_description(__doc__),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flags(p, SceneConfig)
    p.add_argument("--out", type=pathlib.Path,
                   help="output folder for scene.xml, case.txt, scene.png")
    p.add_argument("--case", type=pathlib.Path, help="rebuild the scene of this case file")
    p.add_argument("--catalog", type=pathlib.Path, default=None,
                   help="a user mesh folder with catalog.json (default: the built-in catalog)")
    p.add_argument("--catalog-json", action="store_true", help="print the catalog as JSON")
    p.add_argument("--no-png", action="store_true", help="skip scene.png")
    p.add_argument("--build-cache", action="store_true",
                   help="(developers) rebuild the coacd and fit caches shipped in the package")
    return p


def _catalog(path):
    from apeg_mjx.scene_gen.catalog import builtin_catalog
    from apeg_mjx.scene_gen.user_catalog import load_user_catalog

    return builtin_catalog() if path is None else load_user_catalog(path)


def _print_catalog(catalog) -> None:
    from apeg_mjx.scene_gen.assets import object_asset

    print(json.dumps([object_asset(m).summary() for m in catalog.models], indent=1))


def _build_cache(catalog) -> None:
    import shutil

    from apeg_mjx.scene_gen.assets import build_asset
    from apeg_mjx.scene_gen.decompose import PACKAGED_DATA

    for kind in ("coacd", "fits"):
        shutil.rmtree(PACKAGED_DATA / kind, ignore_errors=True)
    for m in catalog.models:
        t = time.perf_counter()
        a = build_asset(m, write_to=PACKAGED_DATA)
        print(f"{m.name:20s} parts {len(a.parts):2d} primitives {len(a.primitives):2d} "
              f"IoU {a.fit_iou:.3f}  {time.perf_counter() - t:5.1f} s", flush=True)


def main(argv=None) -> int:
    from apeg_mjx.io_utils import atomic_write_text
    from apeg_mjx.scene_gen.case_file import CaseFileError, read_case, write_case
    from apeg_mjx.scene_gen.language import UnknownKeywordError
    from apeg_mjx.scene_gen.occlusion import target_occlusion
    from apeg_mjx.scene_gen.render import render_png
    from apeg_mjx.scene_gen.scene import (
        SceneConfig,
        SceneGenerationError,
        generate_scene,
        scene_xml,
    )
    from apeg_mjx.scene_gen.user_catalog import CatalogError

    args = _parser().parse_args(argv)
    try:
        catalog = _catalog(args.catalog)
        if args.catalog_json:
            _print_catalog(catalog)
            return 0
        if args.build_cache:
            _build_cache(catalog)
            return 0
        if args.out is None:
            print("error: --out DIR is required to write a scene", file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        if args.case is not None:
            scene = read_case(args.case, catalog)
        else:
            scene = generate_scene(from_flags(SceneConfig, args), catalog)
        t_gen = time.perf_counter() - t0
        out = args.out
        atomic_write_text(out / "scene.xml", scene_xml(scene, catalog))
        write_case(scene, out / "case.txt")
        if not args.no_png:
            render_png(scene, out / "scene.png", catalog)
    except (CatalogError, CaseFileError, UnknownKeywordError, SceneGenerationError,
            ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    targets = ", ".join(f"{i} ({scene.object_names[i]})" for i in scene.target_ids)
    print(f"scene: {len(scene.object_names)} objects, instruction {scene.instruction!r}, "
          f"keyword {scene.keyword!r}, targets {targets}")
    print(f"target occlusion rate from above (least occluded target): "
          f"{target_occlusion(scene, catalog):.2f}")
    print(f"{'loaded' if args.case else 'generated and settled'} in {t_gen:.1f} s; wrote "
          f"{out / 'scene.xml'}, {out / 'case.txt'}"
          + ("" if args.no_png else f", {out / 'scene.png'}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
