"""The object catalog: procedurally built, watertight trimesh models with language metadata.

Every model is built from a short recipe (revolved profiles for mugs, cups, bowls, bottles; a
swept, tapered curve for bananas; boxes, cylinders, spheres, tori and their unions for the rest),
in metres, in an object frame whose origin is the mesh's centre of mass. Keywords follow VLG's
style: a label (``banana``), a general class (``fruit``), a colour and a shape (``yellow``,
``long``) and functions (``eat``). A keyword matches a model when it is any of those fields.

The vocabularies below are closed: a model's fields must come from them (checked at import), and
each keyword of the vocabulary must match at least one model (checked by the tests).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import numpy as np
import trimesh

# --- vocabularies ---------------------------------------------------------------------------

CLASSES = ("fruit", "vegetable", "food", "container", "kitchenware", "tool", "toy",
           "stationery", "toiletry", "electronics")
COLOURS = {  # name -> RGBA in [0, 1]
    "red": (0.80, 0.12, 0.10, 1.0), "yellow": (0.95, 0.82, 0.15, 1.0),
    "green": (0.25, 0.65, 0.20, 1.0), "blue": (0.15, 0.35, 0.80, 1.0),
    "orange": (0.95, 0.55, 0.10, 1.0), "white": (0.92, 0.92, 0.90, 1.0),
    "black": (0.12, 0.12, 0.12, 1.0), "brown": (0.50, 0.32, 0.16, 1.0),
    "purple": (0.50, 0.20, 0.60, 1.0), "pink": (0.95, 0.55, 0.70, 1.0),
    "grey": (0.55, 0.55, 0.58, 1.0),
}
SHAPES = ("round", "long", "cuboid", "cylindrical", "ring")
FUNCTIONS = ("eat", "drink", "play", "cut", "hold other things", "write", "clean", "fix things")


@dataclasses.dataclass(frozen=True)
class ObjectModel:
    """One catalog entry: metadata plus the recipe that builds its mesh.

    ``density`` in kg/m^3 is the effective density of the solid mesh (hollow or filled real
    objects get a lower value), so mass = mesh volume * density.
    """

    name: str
    label: str
    object_class: str
    colour: str
    shape: str
    functions: tuple[str, ...]
    density: float
    build: Callable[[], trimesh.Trimesh] = dataclasses.field(compare=False, repr=False)
    concave: bool = False  # decomposed with coacd when True; its convex hull is used otherwise
    source: str = "builtin"  # "builtin" or the mesh file of a user's model
    extra_keywords: tuple[str, ...] = ()  # a user's own keywords beyond the fields above

    @property
    def keywords(self) -> tuple[str, ...]:
        """Every keyword this model matches, label first."""
        out = [self.label, self.object_class, self.colour, self.shape, *self.functions,
               *self.extra_keywords]
        return tuple(dict.fromkeys(out))

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return COLOURS[self.colour]

    def matches(self, keyword: str) -> bool:
        return keyword in self.keywords


def keyword_kind(keyword: str) -> str:
    """'function' for function keywords (they take the template 'Get something to ...')."""
    return "function" if keyword in FUNCTIONS else "attribute"


# --- mesh recipes (metres) --------------------------------------------------------------------

def _finish(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge, orient and centre a mesh at its centre of mass; it must come out watertight."""
    mesh = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=True)
    mesh.merge_vertices()
    trimesh.repair.fix_normals(mesh)
    if not mesh.is_watertight:
        raise RuntimeError("recipe produced a mesh that is not watertight")
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def _union(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _revolve(profile: list[tuple[float, float]], sections: int = 32) -> trimesh.Trimesh:
    """Revolve an (r, z) profile about z. The profile runs from the axis back to the axis."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=sections)


def _moved(mesh: trimesh.Trimesh, xyz=(0.0, 0.0, 0.0), rot_axis=None, angle=0.0):
    mesh = mesh.copy()
    if rot_axis is not None:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(angle, rot_axis))
    mesh.apply_translation(xyz)
    return mesh


def sphere(r: float):
    return trimesh.creation.icosphere(subdivisions=2, radius=r)


def ellipsoid(a: float, b: float, c: float):
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    m.apply_scale((a, b, c))
    return m


def box(x: float, y: float, z: float):
    return trimesh.creation.box(extents=(x, y, z))


def cylinder(r: float, h: float, sections: int = 24):
    return trimesh.creation.cylinder(radius=r, height=h, sections=sections)


def capsule(r: float, h: float):
    """Capsule of radius r and total length h along z."""
    return trimesh.creation.capsule(height=h - 2 * r, radius=r, count=(16, 16))


def torus(R: float, r: float):
    return trimesh.creation.torus(major_radius=R, minor_radius=r, major_sections=32,
                                  minor_sections=12)


def ring_tube(r_in: float, r_out: float, h: float):
    """A tape roll: an annulus of inner and outer radius, height h (a revolved rectangle)."""
    prof = [(r_in, 0.0), (r_out, 0.0), (r_out, h), (r_in, h), (r_in, 0.0)]
    return _revolve(prof, sections=32)


def cup_shell(r_bottom: float, r_top: float, h: float, wall: float):
    """An open cup: a revolved thin-walled profile, flat bottom of thickness ``wall``."""
    prof = [(0.0, 0.0), (r_bottom, 0.0), (r_top, h), (r_top - wall, h),
            (r_bottom - wall, wall), (0.0, wall)]
    return _revolve(prof)


def mug(r: float, h: float, wall: float = 0.006):
    body = cup_shell(r, r, h, wall)
    handle = _moved(torus(0.42 * h * 0.6, 0.006), (r + 0.2 * h * 0.6, 0, 0.5 * h), (1, 0, 0),
                    np.pi / 2)
    return _union(body, handle)


def bowl(r: float, h: float, wall: float = 0.006):
    """A bowl: flat foot, straight flared wall (a thin-walled frustum), revolved."""
    foot = 0.45 * r
    prof = [(0.0, 0.0), (foot, 0.0), (r, h), (r - wall, h), (foot - 0.5 * wall, wall), (0.0, wall)]
    return _revolve(prof)


def bottle(r: float, h: float, neck_r: float):
    prof = [(0.0, 0.0), (r, 0.0), (r, 0.62 * h), (neck_r, 0.82 * h), (neck_r, h), (0.0, h)]
    return _revolve(prof)


def jar(r: float, h: float):
    prof = [(0.0, 0.0), (r, 0.0), (r, 0.85 * h), (0.85 * r, 0.88 * h), (0.85 * r, h), (0.0, h)]
    return _revolve(prof)


def pear(r: float, h: float):
    prof = [(0.0, 0.0), (0.7 * r, 0.05 * h), (r, 0.3 * h), (0.8 * r, 0.55 * h),
            (0.45 * r, 0.8 * h), (0.3 * r, 0.95 * h), (0.0, h)]
    return _revolve(prof)


def apple(r: float):
    ts = np.linspace(0.15, np.pi - 0.15, 10)
    prof = [(0.0, 0.12 * r)] + [(r * np.sin(t), r * (1 - np.cos(t))) for t in ts] + [(0.0, 1.85 * r)]
    return _revolve(prof)


def cone(r: float, h: float):
    return _revolve([(0.0, 0.0), (r, 0.0), (0.35 * r, 0.85 * h), (0.0, h)])


def egg(r: float, h: float):
    ts = np.linspace(0.0, np.pi, 12)
    prof = [((r * np.sin(t)) * (1.0 - 0.18 * (t / np.pi)), 0.5 * h * (1 - np.cos(t))) for t in ts]
    prof[0] = (0.0, 0.0)
    prof[-1] = (0.0, h)
    return _revolve(prof)


def banana(length: float, r: float, bend: float):
    """A curved, tapered tube: a circle swept along an arc, thinned toward both tips."""
    import shapely.geometry as sg

    arc_half = 0.5 * bend
    radius_of_arc = 0.5 * length / np.sin(arc_half)
    t = np.linspace(-arc_half, arc_half, 24)
    path = np.stack([radius_of_arc * np.sin(t), np.zeros_like(t),
                     radius_of_arc * (1 - np.cos(t))], axis=1)
    mesh = trimesh.creation.sweep_polygon(sg.Point(0, 0).buffer(r, quad_segs=4), path)
    # Taper: move each vertex toward its nearest path point by a factor that falls off to the tips.
    d = np.linalg.norm(mesh.vertices[:, None, :] - path[None, :, :], axis=2)
    k = np.argmin(d, axis=1)
    s = np.abs(t[k] / arc_half)
    scale = 1.0 - 0.65 * s ** 3
    mesh.vertices = path[k] + (mesh.vertices - path[k]) * scale[:, None]
    return mesh


def knife(length: float):
    blade = _moved(box(0.55 * length, 0.022, 0.002), (0.225 * length, 0, 0))
    handle = _moved(box(0.45 * length, 0.018, 0.014), (-0.275 * length, 0, 0))
    return _union(blade, handle)


def screwdriver(length: float, handle_r: float):
    handle = _moved(cylinder(handle_r, 0.4 * length), (0, 0, 0.2 * length))
    shaft = _moved(cylinder(0.003, 0.6 * length, 12), (0, 0, -0.3 * length))
    return _union(handle, shaft)


def hammer(length: float):
    handle = _moved(box(0.022, 0.016, length), (0, 0, 0))
    head = _moved(box(0.10, 0.025, 0.025), (0.02, 0, 0.5 * length - 0.0125))
    return _union(handle, head)


def spoon(length: float):
    handle = _moved(box(0.65 * length, 0.012, 0.004), (-0.175 * length, 0, 0))
    scoop = _moved(ellipsoid(0.2 * length, 0.022, 0.008), (0.3 * length, 0, 0))
    return _union(handle, scoop)


def wrench(length: float):
    bar = box(length, 0.018, 0.006)
    jaw_a = _moved(box(0.012, 0.012, 0.006), (0.5 * length - 0.006, 0.015, 0))
    jaw_b = _moved(box(0.012, 0.012, 0.006), (0.5 * length - 0.006, -0.015, 0))
    return _union(bar, jaw_a, jaw_b)


def toy_car(length: float):
    body = box(length, 0.45 * length, 0.22 * length)
    cabin = _moved(box(0.5 * length, 0.4 * length, 0.2 * length), (-0.05 * length, 0, 0.2 * length))
    wheels = [
        _moved(cylinder(0.12 * length, 0.06 * length, 16), (sx * 0.32 * length, sy * 0.23 * length,
                                                            -0.1 * length), (1, 0, 0), np.pi / 2)
        for sx in (-1, 1) for sy in (-1, 1)]
    return _union(body, cabin, *wheels)


def duck(r: float):
    body = ellipsoid(1.25 * r, r, 0.8 * r)
    head = _moved(sphere(0.55 * r), (0.75 * r, 0, 0.85 * r))
    beak = _moved(ellipsoid(0.35 * r, 0.2 * r, 0.1 * r), (1.3 * r, 0, 0.8 * r))
    return _union(body, head, beak)


def l_block(a: float):
    return _union(_moved(box(2 * a, a, a), (0.5 * a, 0, 0)), _moved(box(a, a, a), (0, 0, a)))


def t_block(a: float):
    return _union(box(3 * a, a, a), _moved(box(a, a, 2 * a), (0, 0, -1.5 * a)))


def flashlight(length: float, r: float):
    body = _moved(cylinder(r, 0.75 * length), (0, 0, -0.125 * length))
    head = _moved(cylinder(1.4 * r, 0.25 * length), (0, 0, 0.375 * length))
    return _union(body, head)


def toothbrush(length: float):
    handle = box(length, 0.012, 0.008)
    bristles = _moved(box(0.025, 0.011, 0.012), (0.5 * length - 0.0125, 0, 0.009))
    return _union(handle, bristles)


def pawn(r: float, h: float):
    prof = [(0.0, 0.0), (r, 0.0), (r, 0.12 * h), (0.45 * r, 0.25 * h), (0.3 * r, 0.65 * h),
            (0.6 * r, 0.7 * h), (0.3 * r, 0.75 * h), (0.45 * r, 0.85 * h), (0.3 * r, 0.97 * h),
            (0.0, h)]
    return _revolve(prof)


# --- the catalog ------------------------------------------------------------------------------

def _m(name, label, cls, colour, shape, functions, density, build, concave=False):
    return ObjectModel(name, label, cls, colour, shape, tuple(functions), float(density), build,
                       concave)


P = functools.partial
BUILTIN_MODELS: tuple[ObjectModel, ...] = (
    # fruit and food (eat)
    _m("banana", "banana", "fruit", "yellow", "long", ["eat"], 950, P(banana, 0.18, 0.017, 1.1), True),
    _m("banana_small", "banana", "fruit", "yellow", "long", ["eat"], 950, P(banana, 0.14, 0.015, 1.3), True),
    _m("banana_green", "banana", "fruit", "green", "long", ["eat"], 950, P(banana, 0.16, 0.016, 0.9), True),
    _m("apple_red", "apple", "fruit", "red", "round", ["eat"], 800, P(apple, 0.037)),
    _m("apple_green", "apple", "fruit", "green", "round", ["eat"], 800, P(apple, 0.034)),
    _m("orange", "orange", "fruit", "orange", "round", ["eat"], 900, P(sphere, 0.038)),
    _m("lemon", "lemon", "fruit", "yellow", "round", ["eat"], 900, P(ellipsoid, 0.038, 0.028, 0.028)),
    _m("pear", "pear", "fruit", "green", "round", ["eat"], 850, P(pear, 0.034, 0.10)),
    _m("pear_yellow", "pear", "fruit", "yellow", "round", ["eat"], 850, P(pear, 0.031, 0.09)),
    _m("peach", "peach", "fruit", "orange", "round", ["eat"], 850, P(sphere, 0.033)),
    _m("plum", "plum", "fruit", "purple", "round", ["eat"], 900, P(ellipsoid, 0.026, 0.024, 0.024)),
    _m("strawberry", "strawberry", "fruit", "red", "round", ["eat"], 800, P(cone, 0.018, 0.04)),
    _m("carrot", "carrot", "vegetable", "orange", "long", ["eat"], 900, P(cone, 0.016, 0.16)),
    _m("potato", "potato", "vegetable", "brown", "round", ["eat"], 1000, P(ellipsoid, 0.045, 0.032, 0.028)),
    _m("tomato", "tomato", "vegetable", "red", "round", ["eat"], 950, P(ellipsoid, 0.033, 0.033, 0.026)),
    _m("eggplant", "eggplant", "vegetable", "purple", "long", ["eat"], 600, P(pear, 0.032, 0.17)),
    _m("egg", "egg", "food", "white", "round", ["eat"], 1030, P(egg, 0.022, 0.058)),
    _m("donut", "donut", "food", "brown", "ring", ["eat"], 400, P(torus, 0.032, 0.014), True),
    _m("corn", "corn", "vegetable", "yellow", "long", ["eat"], 700, P(capsule, 0.022, 0.17)),
    # containers and kitchenware (drink, hold other things)
    _m("mug_red", "mug", "container", "red", "cylindrical", ["drink", "hold other things"], 2000, P(mug, 0.040, 0.090), True),
    _m("mug_blue", "mug", "container", "blue", "cylindrical", ["drink", "hold other things"], 2000, P(mug, 0.036, 0.082), True),
    _m("mug_white", "mug", "container", "white", "cylindrical", ["drink", "hold other things"], 2000, P(mug, 0.042, 0.095), True),
    _m("cup_paper", "cup", "container", "white", "cylindrical", ["drink", "hold other things"], 900, P(cup_shell, 0.028, 0.040, 0.095, 0.004), True),
    _m("cup_green", "cup", "container", "green", "cylindrical", ["drink", "hold other things"], 1100, P(cup_shell, 0.030, 0.036, 0.080, 0.004), True),
    _m("cup_small_red", "cup", "container", "red", "cylindrical", ["drink", "hold other things"], 1100, P(cup_shell, 0.024, 0.030, 0.060, 0.004), True),
    _m("bowl_blue", "bowl", "container", "blue", "round", ["hold other things", "eat"], 1500, P(bowl, 0.058, 0.048, 0.007), True),
    _m("bowl_white", "bowl", "container", "white", "round", ["hold other things", "eat"], 1500, P(bowl, 0.055, 0.045), True),
    _m("bottle_water", "bottle", "container", "blue", "cylindrical", ["drink"], 450, P(bottle, 0.032, 0.21, 0.013)),
    _m("bottle_green", "bottle", "container", "green", "cylindrical", ["drink"], 450, P(bottle, 0.030, 0.19, 0.011)),
    _m("can_soda", "can", "container", "red", "cylindrical", ["drink"], 900, P(cylinder, 0.033, 0.122)),
    _m("can_tuna", "can", "container", "grey", "cylindrical", ["eat"], 900, P(cylinder, 0.042, 0.035)),
    _m("jar", "jar", "container", "orange", "cylindrical", ["hold other things", "eat"], 800, P(jar, 0.035, 0.10)),
    _m("box_cracker", "box", "container", "red", "cuboid", ["eat", "hold other things"], 150, P(box, 0.16, 0.06, 0.21)),
    _m("box_sugar", "box", "container", "white", "cuboid", ["eat", "hold other things"], 250, P(box, 0.09, 0.04, 0.17)),
    _m("box_tea", "box", "container", "green", "cuboid", ["drink", "hold other things"], 200, P(box, 0.12, 0.07, 0.06)),
    _m("spoon", "spoon", "kitchenware", "grey", "long", ["eat"], 2500, P(spoon, 0.16), True),
    _m("knife_kitchen", "knife", "kitchenware", "black", "long", ["cut"], 2500, P(knife, 0.22), True),
    _m("knife_small", "knife", "kitchenware", "grey", "long", ["cut"], 2500, P(knife, 0.16), True),
    # tools (fix things, cut)
    _m("screwdriver_red", "screwdriver", "tool", "red", "long", ["fix things"], 1200, P(screwdriver, 0.19, 0.014), True),
    _m("screwdriver_yellow", "screwdriver", "tool", "yellow", "long", ["fix things"], 1200, P(screwdriver, 0.15, 0.012), True),
    _m("hammer", "hammer", "tool", "brown", "long", ["fix things"], 900, P(hammer, 0.25), True),
    _m("wrench", "wrench", "tool", "grey", "long", ["fix things"], 3000, P(wrench, 0.17), True),
    _m("tape_roll", "tape", "tool", "grey", "ring", ["fix things"], 1000, P(ring_tube, 0.038, 0.052, 0.05), True),
    _m("tape_blue", "tape", "tool", "blue", "ring", ["fix things"], 1000, P(ring_tube, 0.025, 0.036, 0.025), True),
    _m("flashlight", "flashlight", "tool", "black", "cylindrical", ["fix things"], 700, P(flashlight, 0.16, 0.015), True),
    # toys (play)
    _m("ball_tennis", "ball", "toy", "yellow", "round", ["play"], 400, P(sphere, 0.033)),
    _m("ball_red", "ball", "toy", "red", "round", ["play"], 300, P(sphere, 0.035)),
    _m("ball_blue_small", "ball", "toy", "blue", "round", ["play"], 500, P(sphere, 0.022)),
    _m("block_red", "block", "toy", "red", "cuboid", ["play"], 600, P(box, 0.04, 0.04, 0.04)),
    _m("block_blue", "block", "toy", "blue", "cuboid", ["play"], 600, P(box, 0.05, 0.025, 0.025)),
    _m("block_green_l", "block", "toy", "green", "cuboid", ["play"], 600, P(l_block, 0.025), True),
    _m("block_yellow_t", "block", "toy", "yellow", "cuboid", ["play"], 600, P(t_block, 0.022), True),
    _m("dice", "dice", "toy", "white", "cuboid", ["play"], 1200, P(box, 0.025, 0.025, 0.025)),
    _m("rubik_cube", "cube", "toy", "black", "cuboid", ["play"], 600, P(box, 0.056, 0.056, 0.056)),
    _m("toy_car", "car", "toy", "red", "cuboid", ["play"], 500, P(toy_car, 0.10), True),
    _m("rubber_duck", "duck", "toy", "yellow", "round", ["play"], 300, P(duck, 0.035), True),
    _m("ring_toy", "ring", "toy", "orange", "ring", ["play"], 600, P(torus, 0.04, 0.011), True),
    _m("chess_pawn", "pawn", "toy", "black", "round", ["play"], 800, P(pawn, 0.018, 0.06), True),
    # stationery (write)
    _m("marker_black", "marker", "stationery", "black", "long", ["write"], 900, P(capsule, 0.010, 0.13)),
    _m("marker_red", "marker", "stationery", "red", "long", ["write"], 900, P(capsule, 0.009, 0.12)),
    _m("pen_blue", "pen", "stationery", "blue", "long", ["write"], 1100, P(cylinder, 0.006, 0.14, 12)),
    _m("glue_stick", "glue", "stationery", "white", "cylindrical", ["fix things"], 900, P(cylinder, 0.013, 0.09)),
    # toiletries (clean)
    _m("sponge", "sponge", "toiletry", "yellow", "cuboid", ["clean"], 60, P(box, 0.10, 0.065, 0.03)),
    _m("soap_bar", "soap", "toiletry", "pink", "cuboid", ["clean"], 1000, P(box, 0.085, 0.055, 0.028)),
    _m("toothbrush", "toothbrush", "toiletry", "blue", "long", ["clean"], 1000, P(toothbrush, 0.18), True),
    _m("bottle_soap", "bottle", "toiletry", "pink", "cylindrical", ["clean"], 500, P(bottle, 0.028, 0.16, 0.010)),
    # electronics
    _m("phone", "phone", "electronics", "black", "cuboid", ["play"], 2200, P(box, 0.145, 0.07, 0.009)),
    _m("remote", "remote", "electronics", "black", "long", ["play"], 700, P(box, 0.17, 0.045, 0.022)),
    _m("battery", "battery", "electronics", "orange", "cylindrical", ["fix things"], 2500, P(cylinder, 0.007, 0.05, 16)),
)


def validate_model(model: ObjectModel) -> None:
    """Raise ValueError naming the model and every field outside its vocabulary or range."""
    problems = []
    if model.object_class not in CLASSES:
        problems.append(f"class {model.object_class!r} not in {CLASSES}")
    if model.colour not in COLOURS:
        problems.append(f"colour {model.colour!r} not in {tuple(COLOURS)}")
    if model.shape not in SHAPES:
        problems.append(f"shape {model.shape!r} not in {SHAPES}")
    for f in model.functions:
        if f not in FUNCTIONS:
            problems.append(f"function {f!r} not in {FUNCTIONS}")
    if not 10.0 <= model.density <= 20000.0:
        problems.append(f"density {model.density} kg/m^3 outside [10, 20000]")
    if not model.name or any(c.isspace() for c in model.name):
        problems.append(f"name {model.name!r} must be non-empty without spaces")
    if not model.label or model.label != model.label.strip().lower():
        problems.append(f"label {model.label!r} must be a non-empty lower-case word")
    if problems:
        raise ValueError(f"object model {model.name!r} ({model.source}): " + "; ".join(problems))


for _model in BUILTIN_MODELS:
    validate_model(_model)
assert len({m.name for m in BUILTIN_MODELS}) == len(BUILTIN_MODELS), "duplicate model names"


@dataclasses.dataclass(frozen=True)
class Catalog:
    """An ordered set of object models with name lookup and keyword matching."""

    models: tuple[ObjectModel, ...]

    def __post_init__(self):
        if not self.models:
            raise ValueError("a catalog needs at least one object model")
        names = [m.name for m in self.models]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate object model names in catalog: {dup}")

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, name: str) -> ObjectModel:
        for m in self.models:
            if m.name == name:
                return m
        raise KeyError(f"no object model named {name!r}; known: {[m.name for m in self.models]}")

    @property
    def keywords(self) -> tuple[str, ...]:
        """All keywords any model matches, sorted (multi-word keywords included)."""
        return tuple(sorted({k for m in self.models for k in m.keywords}))

    def matching(self, keyword: str) -> tuple[ObjectModel, ...]:
        return tuple(m for m in self.models if m.matches(keyword))


@functools.lru_cache(maxsize=1)
def builtin_catalog() -> Catalog:
    return Catalog(BUILTIN_MODELS)


@functools.lru_cache(maxsize=None)
def _built_mesh(model: ObjectModel) -> trimesh.Trimesh:
    return _finish(model.build())


def model_mesh(model: ObjectModel) -> trimesh.Trimesh:
    """The model's watertight mesh in its object frame (origin at the centre of mass), metres.

    A copy: callers may transform it freely.
    """
    return _built_mesh(model).copy()
