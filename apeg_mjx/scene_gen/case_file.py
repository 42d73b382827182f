"""Test-case files in VLG's style: the instruction, the target ids, one object and pose a line.

Format (UTF-8 text; lines starting with '#' are comments, except the recognised headers)::

    # apeg-mjx case v1
    # keyword: banana
    # workspace_size: 0.4
    # settings: {...generator settings as JSON...}
    Give me the banana
    3 7
    banana 0.0123 -0.04 0.021 0.99 0.0 0.0 0.1
    ...

Line 1 after the headers is the instruction, line 2 the 0-based target ids (indices into the
object lines), then ``model_name x y z qw qx qy qz``: world position in metres, quaternion wxyz.
Floats are written with 17 significant digits, so a case loads back to exactly the same scene.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.scene_gen.catalog import Catalog, builtin_catalog
from apeg_mjx.scene_gen.language import parse_keyword
from apeg_mjx.scene_gen.scene import Scene

MAGIC = "# apeg-mjx case v1"


class CaseFileError(ValueError):
    """A case file that cannot be read: names the file, the line and the problem."""


# An object's pose must be finite, above the table (z = 0) and over the workspace (this far past
# its edge at most: settled objects rest inside it), and lower than this (m).
EDGE_TOLERANCE = 0.05
MAX_HEIGHT = 1.0


def format_case(scene: Scene) -> str:
    """The case file text of ``scene``; a model name the format cannot hold is refused."""
    for name in scene.object_names:
        if not name or name.startswith("#") or any(c.isspace() for c in name):
            raise CaseFileError(f"object model name {name!r} cannot go into a case file (one "
                                "word, not starting with '#')")
    lines = [MAGIC, f"# keyword: {scene.keyword}", f"# workspace_size: {scene.workspace_size!r}",
             f"# settings: {scene.settings}", scene.instruction,
             " ".join(str(t) for t in scene.target_ids)]
    for name, pose in zip(scene.object_names, scene.poses):
        lines.append(name + " " + " ".join(f"{float(v):.17g}" for v in pose))
    return "\n".join(lines) + "\n"


def write_case(scene: Scene, path) -> pathlib.Path:
    return atomic_write_text(path, format_case(scene))


def read_case(path, catalog: Catalog | None = None) -> Scene:
    """Load a case file back into a Scene; every model name must be in ``catalog``."""
    catalog = catalog or builtin_catalog()
    path = pathlib.Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise CaseFileError(f"case file {path}: cannot be read ({e})") from e
    raw = text.splitlines()
    if not raw or raw[0].strip() != MAGIC:
        raise CaseFileError(f"case file {path}, line 1: expected the header {MAGIC!r}")
    headers, body = {}, []
    for lineno, line in enumerate(raw, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep:
                headers[key.strip()] = value.strip()
            continue
        body.append((lineno, s))
    if len(body) < 2:
        raise CaseFileError(f"case file {path}: needs an instruction line and a target-ids line")
    (_, instruction), (tline, target_text) = body[0], body[1]
    try:
        targets = tuple(int(t) for t in target_text.split())
    except ValueError:
        raise CaseFileError(f"case file {path}, line {tline}: target ids must be integers, got "
                            f"{target_text!r}") from None
    names, poses = [], []
    for lineno, s in body[2:]:
        parts = s.split()
        if len(parts) != 8:
            raise CaseFileError(f"case file {path}, line {lineno}: expected 'name x y z qw qx qy "
                                f"qz' (8 fields), got {len(parts)}")
        try:
            catalog[parts[0]]
        except KeyError:
            raise CaseFileError(f"case file {path}, line {lineno}: unknown object model "
                                f"{parts[0]!r}") from None
        try:
            pose = [float(v) for v in parts[1:]]
        except ValueError:
            raise CaseFileError(f"case file {path}, line {lineno}: pose values must be numbers")
        if not np.all(np.isfinite(pose)) or abs(np.linalg.norm(pose[3:]) - 1.0) > 1e-6:
            raise CaseFileError(f"case file {path}, line {lineno}: pose must be finite with a unit "
                                f"quaternion, got {pose}")
        names.append(parts[0])
        poses.append(pose)
    if not names:
        raise CaseFileError(f"case file {path}: no object lines")
    bad = [t for t in targets if not 0 <= t < len(names)]
    if bad:
        raise CaseFileError(f"case file {path}, line {tline}: target ids {bad} outside "
                            f"[0, {len(names) - 1}]")
    keyword = headers.get("keyword") or parse_keyword(instruction, catalog)
    if keyword not in catalog.keywords:
        raise CaseFileError(f"case file {path}: keyword {keyword!r} is not one of the catalog's "
                            f"({len(catalog.keywords)} keywords, e.g. banana, fruit, yellow)")
    matching = tuple(i for i, n in enumerate(names) if catalog[n].matches(keyword))
    if not targets or tuple(sorted(targets)) != matching:
        raise CaseFileError(f"case file {path}, line {tline}: target ids {list(targets)} are not "
                            f"the objects matching keyword {keyword!r} ({list(matching)})")
    try:
        workspace = float(headers.get("workspace_size", "0.4"))
    except ValueError:
        raise CaseFileError(f"case file {path}: workspace_size header is not a number") from None
    reach = 0.5 * workspace + EDGE_TOLERANCE
    for (lineno, _), pose in zip(body[2:], poses):
        x, y, z = pose[:3]
        if not (abs(x) <= reach and abs(y) <= reach and 0.0 <= z <= MAX_HEIGHT):
            raise CaseFileError(f"case file {path}, line {lineno}: position {pose[:3]} is not "
                                f"over the {workspace} m workspace (|x|, |y| <= {reach:g}) "
                                f"between the table and {MAX_HEIGHT} m")
    try:
        settings = json.loads(headers.get("settings", "{}"))
    except ValueError:
        raise CaseFileError(f"case file {path}: the settings header is not JSON") from None
    if isinstance(settings, dict) and settings.get("objects", len(names)) != len(names):
        raise CaseFileError(f"case file {path}: {len(names)} object lines, but its settings "
                            f"header says {settings['objects']} objects (a cut file?)")
    return Scene(instruction, keyword, tuple(names), np.array(poses), targets, workspace,
                 headers.get("settings", "{}"))
