"""The grasp world as an ``MjSpec``: a table, polygon prisms as boxes on feet, the two-finger hand.

Units: the builder takes retina units (cm) and radians and writes SI (m, kg, N) into the model.

Objects. MJX cannot vary mesh vertices per trial, so every object is a union of at most
``boxes_per_object`` boxes (``object_boxes``: the polygon sliced into slabs along its best axis, each
slab's cross-section as boxes, adjacent slabs merged greedily where that costs least area) standing on
``feet`` small spheres at its convex hull's extreme vertices. The boxes touch only the hand; the feet
touch only the table: a rigid prism on a plane is carried by its base's hull, so feet give the same
support for a quarter of the contacts of box-on-plane. Mass and inertia are the exact prism's
(``prism_inertia``), not the boxes'. Objects do not touch one another (they start ``CLEARANCE`` apart).

Stacks (``TrialConfig.supports``, 0 by default): slot ``i`` (1 <= i <= supports) may rest on slot
``i - 1``: its feet touch that slot's boxes through a contact bit of their own (``_support_bit``), so
stacked bodies bear on each other while side-by-side ones still never touch. It adds 4 feet x
``boxes_per_object`` sphere-box pairs per stacked slot, to every model of that config (topology is
fixed), so it is off unless asked for. Each object may have its own base and top (``build(levels=)``).

Padding. Every model has the same topology (``max_objects`` objects of ``boxes_per_object`` boxes):
unused boxes sit 10 m below their body, unused objects rest 1 m off the table's patch, so one compiled
MJX program serves every scene and only sizes, positions and inertias vary.

Hand (CONVENTIONS.md, fingers in the hand frame ``s`` along ``theta``, ``t`` to its left): a palm body on
slide x, y, z and a yaw hinge (position servos), origin at the palm centre at the fingers' base and at
fingertip height; the palm plate ``-fw <= s <= 0``, ``|t| <= w/2 + fw`` reaches down as far as the
fingertips, so a palm over an object stops the descent; two box fingers ``l`` long, ``fw`` thick on slides
along ``t`` whose joint value is the inner face's distance from the axis, closed by force-limited servos.
"""
from __future__ import annotations

import functools
import math

import mujoco
import numpy as np

from tectum.raster import polygon_area

__all__ = ["object_boxes", "feet", "prism_inertia", "build", "HAND_JOINTS", "CM", "FOOT_MARGIN"]

CM = 0.01  # metres per retina unit
HAND_JOINTS = ("x", "y", "z", "yaw", "left", "right")  # hand qpos / ctrl layout, first in the model
_PAD_DEPTH = 10.0  # metres below its body that an unused box is parked
_PARK = 1.0  # metres beyond the table's patch where unused objects rest
_FOOT_RADIUS = 0.2  # cm
# contype / conaffinity bits: feet touch the table, object boxes touch the hand, nothing else touches
_TABLE, _FOOT, _OBJECT, _HAND = (0, 2), (2, 0), (4, 0), (0, 4)


# --- objects as boxes -------------------------------------------------------------------------------

def _edges(p):
    """Polygon ``p`` (``[n, 2]`` in (u, v)) as its edges' ``(u_a, v_a, u_b, v_b - v_a, u_b - u_a)``, each
    ``[n]`` (edge ``k`` runs from vertex ``k`` to ``k + 1``), for ``_sections``."""
    a, b = p, np.roll(p, -1, 0)
    return a[:, 0], a[:, 1], b[:, 0], b[:, 1] - a[:, 1], b[:, 0] - a[:, 0]


def _sections(edges, us):
    """For each ``u`` of ``us``, the intervals ``[k, 2]`` of ``v`` where the line ``u = const`` crosses
    the polygon of ``edges`` (``_edges``): a list, one a line."""
    ua, va, ub, dv, du = edges
    us = np.asarray(us, np.float64)[:, None]
    hit = (ua <= us) != (ub <= us)  # half-open, so a line through a vertex counts it once
    with np.errstate(divide="ignore", invalid="ignore"):  # edges along u never cross: not read
        v = va + (us - ua) * dv / du
    return [np.sort(v[k, hit[k]]).reshape(-1, 2) for k in range(len(us))]


def _symdiff(a, b):
    """Length of the symmetric difference of two sets of disjoint intervals."""
    def covered(iv, x):
        return np.any((iv[:, :1] <= x) & (x < iv[:, 1:]), 0) if len(iv) else np.zeros(len(x), bool)
    cuts = np.unique(np.concatenate([a.ravel(), b.ravel()]))
    if len(cuts) < 2:
        return 0.0
    mid = (cuts[:-1] + cuts[1:]) / 2
    return float(np.sum(np.diff(cuts) * (covered(a, mid) != covered(b, mid))))


_SAMPLES = 5  # lines per slab on which a slab's boxes are compared with the polygon


def _slab(edges, u0, u1):
    """(intervals at the slab's middle, area error of those boxes against the polygon) for slab
    ``u0 <= u <= u1`` of the polygon of ``edges`` (``_edges``)."""
    us = u0 + (u1 - u0) * (np.arange(_SAMPLES) + 0.5) / _SAMPLES
    iv, *lines = _sections(edges, [(u0 + u1) / 2, *us])
    err = (u1 - u0) * np.mean([_symdiff(line, iv) for line in lines])
    return iv, err


_MAX_SLAB = 1.0  # cm: the widest starting slab, so that tapers and curves can be followed
_MIN_SLAB = 0.25  # cm: vertex cuts closer than this share a slab
_FREE_MERGE = 1e-4  # of the polygon's area: a merge costing less than this is free (float noise, e.g.
# a grip angle rounded for the cache tilts a rectangle's strips by 1e-7 rad; an absolute 1e-9 cm^2 left
# a 6 x 2 bar as six 1 cm strips, and a palm on it then met 6 boxes: contact overflow)


def _boxes_along(p, max_boxes):
    """Greedy slabbing of ``p`` (already in its (u, v) frame): start with slabs between consecutive
    vertex ``u`` (split to at most ``_MAX_SLAB`` wide); merge the neighbours that cost least error,
    free merges (under ``_FREE_MERGE`` of the area) always, until at most ``max_boxes`` boxes remain. Returns (boxes ``[k, 4]`` as
    (u0, u1, v0, v1), total area error)."""
    cuts = [p[:, 0].min()]
    for u in np.unique(p[:, 0])[1:]:
        if u - cuts[-1] >= _MIN_SLAB or u == p[:, 0].max():
            cuts += list(np.linspace(cuts[-1], u, int(np.ceil((u - cuts[-1]) / _MAX_SLAB)) + 1)[1:])
    e = _edges(p)
    slabs = [(cuts[i], cuts[i + 1]) + _slab(e, cuts[i], cuts[i + 1]) for i in range(len(cuts) - 1)]
    merged = [_slab(e, slabs[i][0], slabs[i + 1][1]) for i in range(len(slabs) - 1)]
    free = _FREE_MERGE * abs(polygon_area(p))
    while len(slabs) > 1:
        cost = [m[1] - slabs[i][3] - slabs[i + 1][3] for i, m in enumerate(merged)]
        i = int(np.argmin(cost))
        if sum(len(s[2]) for s in slabs) <= max_boxes and cost[i] > free:
            break
        slabs[i:i + 2] = [(slabs[i][0], slabs[i + 1][1]) + merged[i]]
        merged[max(i - 1, 0):i + 2] = [_slab(e, slabs[j][0], slabs[j + 1][1])
                                       for j in range(max(i - 1, 0), min(i + 1, len(slabs) - 1))]
    if sum(len(s[2]) for s in slabs) > max_boxes:
        raise ValueError(f"polygon needs more than {max_boxes} boxes in any slabbing")
    boxes = np.array([(u0, u1, a, b) for u0, u1, iv, _ in slabs for a, b in iv])
    return boxes, sum(s[3] for s in slabs)


_GRIP_SLACK = 0.03  # of the polygon's area: how much more error the grip-aligned slabbing may cost


def object_boxes(polygon, max_boxes: int = 8, grip: float | None = None) -> np.ndarray:
    """Boxes approximating a simple CCW polygon, tried along its principal axis and its longest edge,
    the better kept; with ``grip`` (the hand's ``theta``) also as strips parallel to the fingers, kept
    when its area error is within ``_GRIP_SLACK`` of the best. Strips parallel to the fingers put one
    box against each finger's inner face; slabs across them put the faces of several (a curved side
    becomes a staircase), and each box in reach costs MJX a box-box pair (``max_geom_pairs``).

    Args:
      polygon: ``[n, 2]`` vertices, retina units.
      max_boxes: most boxes allowed.
      grip: radians, or None.
    Returns:
      ``[k, 5]`` rows ``(cx, cy, angle, half_u, half_v)``: centre (retina units), the box's long-axis
      angle (radians) and half extents along it and across it.
    """
    p = np.asarray(polygon, float)
    c = p.mean(0)
    q = p - c
    cov = q.T @ q
    evals, evecs = np.linalg.eigh(cov)
    edges = np.roll(p, -1, 0) - p
    longest = np.argsort(-np.linalg.norm(edges, axis=1))[:1]
    angles = [math.atan2(evecs[1, 1], evecs[0, 1])] + [math.atan2(e[1], e[0]) for e in edges[longest]]
    best = None
    for ang in angles:
        rot = np.array([[math.cos(ang), math.sin(ang)], [-math.sin(ang), math.cos(ang)]])
        boxes, err = _boxes_along(q @ rot.T, max_boxes)
        if best is None or err < best[2] - 1e-9:
            best = (ang, boxes, err)
    if grip is not None:
        ang = grip + math.pi / 2  # slab cuts along the fingers' closing axis t: strips parallel to s
        rot = np.array([[math.cos(ang), math.sin(ang)], [-math.sin(ang), math.cos(ang)]])
        boxes, err = _boxes_along(q @ rot.T, max_boxes)
        if err <= best[2] + _GRIP_SLACK * polygon_area(p):
            best = (ang, boxes, err)
    ang, boxes, _ = best
    uc, vc = (boxes[:, 0] + boxes[:, 1]) / 2, (boxes[:, 2] + boxes[:, 3]) / 2
    centre = c + np.stack([uc * math.cos(ang) - vc * math.sin(ang), uc * math.sin(ang) + vc * math.cos(ang)], 1)
    return np.column_stack([centre, np.full(len(boxes), ang), (boxes[:, 1] - boxes[:, 0]) / 2,
                            (boxes[:, 3] - boxes[:, 2]) / 2])


FOOT_MARGIN = 0.5  # cm: the centre of mass lies at least this far inside the feet's support (or as far as the hull allows)


def _depth(points, c):
    """How far ``c`` lies inside the convex hull of ``points [k, 2]`` (negative: outside)."""
    from scipy.spatial import ConvexHull

    try:
        eq = ConvexHull(points).equations  # rows (a, b, off): a x + b y + off <= 0 inside, (a, b) unit
    except Exception:  # collinear feet: no area, nothing carried
        return -np.inf
    return float(-np.max(eq[:, :2] @ c + eq[:, 2]))


def feet(polygon, n: int = 4) -> np.ndarray:
    """``[n, 2]`` support points among the polygon's convex hull vertices: farthest-point picks, first
    the one farthest from the centroid (a rectangle gives its four corners); where those leave the
    prism's centre of mass (its area centroid) less than ``FOOT_MARGIN`` inside their support, the
    hull's extreme vertices along ``n`` evenly turned directions (16 turns tried) that hold it deepest.
    A rigid prism on a plane is carried by its base's hull; feet whose hull misses the centre of mass
    tip it over by itself (a 3.3 x 15 cm curved urdf part, 641, fell on its side before the hand came:
    its farthest-point feet left the centroid 1.05 cm outside)."""
    from scipy.spatial import ConvexHull

    p = np.asarray(polygon, float)
    hull = p[ConvexHull(p).vertices]
    _, c, _ = prism_inertia(p, 1.0, 1.0)
    pick = [int(np.argmax(np.linalg.norm(hull - p.mean(0), axis=1)))]
    while len(pick) < n:
        d = np.min(np.linalg.norm(hull[:, None] - hull[pick][None], axis=-1), axis=1)
        pick.append(int(np.argmax(d)))
    best = hull[pick]
    depth = _depth(best, c)
    if depth >= FOOT_MARGIN or len(hull) <= n:
        return best
    for turn in np.arange(16) / 16 * 2 * np.pi / n:
        a = turn + 2 * np.pi * np.arange(n) / n
        idx = np.argmax((hull - c) @ np.stack([np.cos(a), np.sin(a)]), 0)
        if len(set(idx.tolist())) < n:
            continue
        d = _depth(hull[idx], c)
        if d > depth:
            best, depth = hull[idx], d
    return best


def prism_inertia(polygon, height: float, density: float):
    """Mass (kg), centroid (cm, [2]) and inertia about the centre of mass (kg m^2, MuJoCo's
    ``fullinertia`` order ixx, iyy, izz, ixy, ixz, iyz) of a polygon prism ``height`` cm tall of
    ``density`` g/cm^3."""
    p = np.asarray(polygon, float)
    a = polygon_area(p)
    x0, y0 = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cr = x0 * y1 - x1 * y0
    cx = np.sum((x0 + x1) * cr) / (6 * a)
    cy = np.sum((y0 + y1) * cr) / (6 * a)
    ixx = np.sum((y0 ** 2 + y0 * y1 + y1 ** 2) * cr) / 12 - a * cy ** 2  # int y'^2 dA, cm^4
    iyy = np.sum((x0 ** 2 + x0 * x1 + x1 ** 2) * cr) / 12 - a * cx ** 2
    ixy = np.sum((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * cr) / 24 - a * cx * cy
    mass = density * a * height * 1e-3
    rho = mass / a  # kg per cm^2 of footprint
    hz = mass * height ** 2 / 12
    inertia = np.array([rho * ixx + hz, rho * iyy + hz, rho * (ixx + iyy), -rho * ixy, 0.0, 0.0]) * CM ** 2
    return mass, np.array([cx, cy]), inertia


# --- the model --------------------------------------------------------------------------------------

def _quat_z(angle):
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.array([0.0, 0.0, 1.0]), angle)
    return q


def _contact(geom, bits, friction=None):
    geom.contype, geom.conaffinity = bits
    if friction is not None:
        geom.friction = [friction, 0.005, 0.0001]


@functools.lru_cache(maxsize=4096)
def _pieces(key, shape, max_boxes, n_feet, grip):
    """``(boxes, feet)`` of the polygon whose float64 bytes are ``key``: the slabbing costs 10-60 ms a
    polygon in Python, and the same polygons come back (parked slots in every model, MJX then native)."""
    polygon = np.frombuffer(key).reshape(shape)
    return object_boxes(polygon, max_boxes, grip), feet(polygon, n_feet)


def _support_bit(i):
    """The contact bit by which slot ``i``'s feet touch slot ``i - 1``'s boxes (slots 1 .. cfg.supports)."""
    return 8 << (i - 1)


def _add_object(spec, i, polygon, cfg, grip=None, level=None, mass=None):
    """Free body ``obj{i}`` at the polygon's centroid, its prism from ``level = (base, top)`` cm above
    the table (default ``(0, cfg.height)``), of ``mass`` kg (default: ``cfg.density`` times the
    prism's volume; either way the inertia is the uniform prism's); None parks a unit cube off-table. With ``cfg.supports``,
    the feet of slot ``1 <= i <= cfg.supports`` also touch slot ``i - 1``'s boxes (a body resting on
    the one before it), and that slot's boxes are touched by them."""
    if polygon is None:
        polygon, grip, level, mass = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) + [-_PARK / CM * (i + 1), -_PARK / CM], None, None, None
    base, top = (0.0, cfg.height) if level is None else (float(level[0]), float(level[1]))
    tall = top - base
    polygon = np.ascontiguousarray(polygon, np.float64)
    density = cfg.density if mass is None else float(mass) * 1e3 / (polygon_area(polygon) * tall)  # g/cm^3
    mass, c, inertia = prism_inertia(polygon, tall, density)
    body = spec.worldbody.add_body(name=f"obj{i}", pos=[c[0] * CM, c[1] * CM, base * CM])
    body.add_freejoint()
    body.explicitinertial = True
    body.mass, body.ipos, body.fullinertia = mass, [0.0, 0.0, tall * CM / 2], inertia
    supports = getattr(cfg, "supports", 0)
    box_bits = (_OBJECT[0], _support_bit(i + 1)) if i + 1 <= supports else _OBJECT
    foot_bits = (_FOOT[0] | _support_bit(i), _FOOT[1]) if 1 <= i <= supports else _FOOT
    grip = None if grip is None else round(float(grip) % math.pi, 6)  # strips are symmetric under a half turn
    boxes, support = _pieces(polygon.tobytes(), polygon.shape, cfg.boxes_per_object, cfg.feet, grip)
    for k in range(cfg.boxes_per_object):
        g = body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, name=f"obj{i}_box{k}")
        if k < len(boxes):
            bx, by, ang, hu, hv = boxes[k]
            g.pos = [(bx - c[0]) * CM, (by - c[1]) * CM, tall * CM / 2]
            g.quat, g.size = _quat_z(ang), [hu * CM, hv * CM, tall * CM / 2]
        else:
            g.pos, g.size = [0.0, 0.0, -_PAD_DEPTH], [0.5 * CM] * 3
        _contact(g, box_bits, cfg.object_friction)
        g.mass = 0.0
    for k, (fx, fy) in enumerate(support):
        g = body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, name=f"obj{i}_foot{k}",
                          pos=[(fx - c[0]) * CM, (fy - c[1]) * CM, _FOOT_RADIUS * CM], size=[_FOOT_RADIUS * CM, 0, 0])
        _contact(g, foot_bits, cfg.table_friction)
        g.mass = 0.0


def _add_hand(spec, cfg):
    hand = cfg.hand
    l, fw, w, hf = hand.finger_length * CM, hand.finger_width * CM, hand.max_opening * CM, hand.finger_depth * CM
    palm = spec.worldbody.add_body(name="palm", gravcomp=1.0)
    for name, axis in zip(("x", "y", "z"), np.eye(3)):
        palm.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, damping=cfg.palm_damping)
    palm.add_joint(name="yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], damping=cfg.palm_damping * CM)
    g = palm.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, name="palm", pos=[-fw / 2, 0, hf / 2],
                      size=[fw / 2, w / 2 + fw, hf / 2], mass=cfg.palm_mass)
    _contact(g, _HAND, cfg.finger_friction)
    for name, side in (("left", 1.0), ("right", -1.0)):
        f = palm.add_body(name=name, gravcomp=1.0)
        f.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, side, 0], damping=cfg.finger_damping,
                    range=[0.0, w / 2 + 0.5 * CM])
        g = f.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, name=name, pos=[l / 2, side * fw / 2, hf / 2],
                       size=[l / 2, fw / 2, hf / 2], mass=cfg.finger_mass)
        _contact(g, _HAND, cfg.finger_friction)
    servo = {"x": cfg.palm_kp, "y": cfg.palm_kp, "z": cfg.palm_kp, "yaw": cfg.palm_kp * CM,
             "left": cfg.finger_kp, "right": cfg.finger_kp}
    for name in HAND_JOINTS:
        a = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=servo[name])
        if name in ("left", "right"):
            a.forcelimited, a.forcerange = True, [-cfg.grip_force, cfg.grip_force]
        elif name == "z":
            a.forcelimited, a.forcerange = True, [-cfg.press_force, cfg.press_force]


def build(objects, cfg, grip: float | None = None, levels=None, masses=None) -> mujoco.MjModel:
    """Compile the world for one trial.

    Args:
      objects: list of at most ``cfg.max_objects`` checked CCW polygons ``[n, 2]`` (retina units).
      cfg: a ``sim.TrialConfig``.
      grip: the command's ``theta`` (radians): objects are sliced into strips parallel to the fingers
        where that costs little accuracy (``object_boxes``); None: the most accurate slabbing.
      levels: per object ``(base, top)`` cm above the table (default: all ``(0, cfg.height)``); a body
        with ``base > 0`` rests on the object before it (needs ``cfg.supports``).
      masses: per object kg (default: ``cfg.density`` times each prism's volume). With ``levels`` it
        lets objects of their own heights and masses share one config, hence one compiled MJX program
        (heights and masses enter only batched model fields).
    Returns:
      ``MjModel`` with the hand's six joints first (``HAND_JOINTS``), then one free joint per object
      slot; padded to ``cfg.max_objects`` objects of ``cfg.boxes_per_object`` boxes and ``cfg.feet``
      feet.
    """
    spec = mujoco.MjSpec()
    spec.option.timestep = cfg.dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.iterations, spec.option.ls_iterations = cfg.iterations, cfg.ls_iterations
    spec.add_numeric(name="max_geom_pairs", data=[cfg.max_geom_pairs])
    table = spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, name="table", size=[0, 0, 0.05])
    _contact(table, _TABLE, cfg.table_friction)
    _add_hand(spec, cfg)
    for i in range(cfg.max_objects):
        _add_object(spec, i, objects[i] if i < len(objects) else None, cfg, grip,
                    None if levels is None or i >= len(objects) else levels[i],
                    None if masses is None or i >= len(objects) else masses[i])
    return spec.compile()
