"""Worlds as data: a YAML description of a room, its materials, objects, lights and route.

A world file (``vslam/synth/worlds/*.yaml``) says *what* is there; this module turns it into
oriented boxes (the renderer's only primitive besides the room shell) for one lap's state:
objects flagged ``movable`` shift a little from lap to lap (the paper's moved chairs), doors with
``toggle`` open and shut, and lights change. World axes: x east, y north, z up, metres, with the
room spanning [0, size] on each axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..errors import VslamError

WORLD_DIR = Path(__file__).parent / "worlds"


class WorldError(VslamError):
    pass


@dataclass
class Box:
    center: np.ndarray  # (3,) world
    half: np.ndarray  # (3,) half extents in the box frame
    yaw: float  # rotation about z, radians
    material: str
    mapping: str = "tile"  # 'tile' (repeat every material tile metres) or 'stretch' (one copy per face)

    @property
    def R(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def corners(self) -> np.ndarray:
        sgn = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return self.center + (sgn * self.half) @ self.R.T


def available_worlds() -> list[str]:
    return sorted(p.stem for p in WORLD_DIR.glob("*.yaml"))


def load_world(name_or_path: str) -> dict:
    p = Path(name_or_path)
    if not p.suffix:
        p = WORLD_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        raise WorldError(f"unknown world {name_or_path!r} (built in: {', '.join(available_worlds())})")
    try:
        w = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise WorldError(f"{p}: not valid YAML ({str(e).splitlines()[0]})") from None
    for key in ("room", "materials", "objects", "route", "lights"):
        if key not in w:
            raise WorldError(f"{p}: world has no '{key}' section")
    w.setdefault("name", p.stem)
    return w


# ---------------------------------------------------------------------------------------------
def _box(at, z0, size, yaw, material, mapping="tile") -> Box:
    sx, sy, sz = size
    return Box(np.array([at[0], at[1], z0 + sz / 2.0], float), np.array([sx, sy, sz], float) / 2,
               yaw, material, mapping)


def _local(at, yaw, dx, dy):
    c, s = math.cos(yaw), math.sin(yaw)
    return (at[0] + c * dx - s * dy, at[1] + s * dx + c * dy)


def _wall_frame(room, wall: str, along: float, depth: float):
    """Point on the inside of a wall at distance ``along`` from its left end, and its yaw
    (box x axis along the wall, y axis pointing into the room)."""
    sx, sy, _ = room
    if wall == "south":
        return (along, depth), 0.0
    if wall == "north":
        return (sx - along, sy - depth), math.pi
    if wall == "west":
        return (depth, sy - along), -math.pi / 2
    if wall == "east":
        return (sx - depth, along), math.pi / 2
    raise WorldError(f"unknown wall {wall!r} (north, south, east or west)")


def object_boxes(obj: dict, room, state: dict) -> list[Box]:
    """Expand one object description into boxes (the generic furniture vocabulary)."""
    t = obj["type"]
    yaw = math.radians(obj.get("yaw", 0.0)) + state.get("dyaw", 0.0)
    at = obj.get("at", [0, 0])
    at = (at[0] + state.get("dx", 0.0), at[1] + state.get("dy", 0.0))
    m = obj.get("material", "default")
    out: list[Box] = []
    if t == "box":
        out.append(_box(at, obj.get("z", 0.0), obj["size"], yaw, m, obj.get("map", "tile")))
    elif t == "table":
        sx, sy, h = obj["size"]
        top = obj.get("top_thickness", 0.04)
        leg = obj.get("leg", 0.05)
        out.append(_box(at, h - top, (sx, sy, top), yaw, m))
        lm = obj.get("leg_material", m)
        for ix in (-1, 1):
            for iy in (-1, 1):
                p = _local(at, yaw, ix * (sx / 2 - leg), iy * (sy / 2 - leg))
                out.append(_box(p, 0.0, (leg, leg, h - top), yaw, lm))
    elif t == "chair":
        w = obj.get("width", 0.45)
        hs = obj.get("seat_height", 0.46)
        hb = obj.get("back_height", 0.92)
        leg = 0.04
        out.append(_box(at, hs - 0.05, (w, w, 0.05), yaw, m))
        out.append(_box(_local(at, yaw, 0.0, -w / 2 + 0.025), hs, (w, 0.05, hb - hs), yaw,
                        obj.get("back_material", m)))
        for ix in (-1, 1):
            for iy in (-1, 1):
                p = _local(at, yaw, ix * (w / 2 - leg), iy * (w / 2 - leg))
                out.append(_box(p, 0.0, (leg, leg, hs - 0.05), yaw, obj.get("leg_material", m)))
    elif t == "sofa":
        sx, sy, h = obj["size"]
        arm = 0.18
        seat_h = 0.42
        out.append(_box(at, 0.0, (sx, sy, seat_h), yaw, m))
        out.append(_box(_local(at, yaw, 0, -sy / 2 + 0.1), seat_h, (sx, 0.2, h - seat_h), yaw, m))
        for ix in (-1, 1):
            out.append(_box(_local(at, yaw, ix * (sx / 2 - arm / 2), 0.05), seat_h,
                            (arm, sy - 0.1, 0.22), yaw, m))
        if "cushion_material" in obj:
            for ix in (-1, 1):
                out.append(_box(_local(at, yaw, ix * sx / 4, -sy / 2 + 0.25), seat_h,
                                (sx / 2 - arm, 0.12, 0.38), yaw, obj["cushion_material"],
                                "stretch"))
    elif t == "shelf":
        sx, sy, h = obj["size"]
        n = obj.get("levels", 4)
        side = 0.03
        out.append(_box(_local(at, yaw, 0, -sy / 2 + 0.01), 0.0, (sx, 0.02, h),
                        yaw, obj.get("back_material", m), "stretch"))
        for ix in (-1, 1):
            out.append(_box(_local(at, yaw, ix * (sx / 2 - side / 2), 0), 0.0, (side, sy, h), yaw, m))
        for k in range(n + 1):
            out.append(_box(at, k * (h - 0.03) / n, (sx, sy, 0.03), yaw, m))
        if "books_material" in obj:
            for k in range(n):
                z0 = k * (h - 0.03) / n + 0.03
                hb = (h - 0.03) / n - 0.06
                out.append(_box(_local(at, yaw, 0, -0.02), z0, (sx - 2 * side - 0.02, sy - 0.08,
                                hb), yaw, f"{obj['books_material']}", "stretch"))
    elif t in ("picture", "door", "window", "whiteboard"):
        wall = obj["wall"]
        w, h = obj["size"]
        depth = obj.get("depth", 0.03 if t != "door" else 0.045)
        z0 = obj.get("z", 0.0 if t == "door" else 1.0)
        p, wyaw = _wall_frame(room, wall, obj["along"] + w / 2, depth / 2 + 0.002)
        if t == "door" and state.get("open"):
            # Swung open into the room about its hinge; the dark doorway shows behind it.
            hinge = _local(p, wyaw, -w / 2, 0.0)
            out.append(_box(_local(p, wyaw, 0, -depth / 2 + 0.004), z0, (w, 0.006, h), wyaw,
                            obj.get("opening_material", "doorway"), "stretch"))
            oyaw = wyaw + math.pi / 2
            out.append(_box(_local(hinge, oyaw, w / 2, depth / 2), z0, (w, depth, h), oyaw, m,
                            "stretch"))
        else:
            out.append(_box(p, z0, (w, depth, h), wyaw, m, obj.get("map", "stretch")))
        if "frame_material" in obj:
            fw = 0.04
            for dz, hh in ((z0 - fw, fw), (z0 + h, fw)):
                out.append(_box(p, dz, (w + 2 * fw, depth + 0.01, hh), wyaw, obj["frame_material"]))
            for ix in (-1, 1):
                out.append(_box(_local(p, wyaw, ix * (w / 2 + fw / 2), 0), z0, (fw, depth + 0.01, h),
                                wyaw, obj["frame_material"]))
    else:
        raise WorldError(f"unknown object type {t!r}")
    return out


def box_distance(boxes: list[Box], points: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``points`` (N×3, world) to the nearest of ``boxes`` (0 inside
    one; inf without boxes)."""
    points = np.asarray(points, float).reshape(-1, 3)
    best = np.full(len(points), np.inf)
    for b in boxes:
        q = np.abs((points - b.center) @ b.R) - b.half  # in the box's frame, past each face
        np.minimum(best, np.linalg.norm(np.maximum(q, 0.0), axis=1), out=best)
    return best


def wall_distance(world: dict, points: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``points`` (N×3) to the nearest wall of the room (0 outside)."""
    points = np.asarray(points, float).reshape(-1, 3)
    size = np.asarray(world["room"]["size"], float)[:2]
    return np.maximum(np.minimum(points[:, :2], size - points[:, :2]).min(axis=1), 0.0)


MOVE_TRIES = 12  # draws of a movable object's shift before it stays where the file puts it


def lap_state(world: dict, lap: int, seed: int, moved_objects: bool = True,
              doors: bool = True, path: np.ndarray | None = None,
              clearance: float = 0.0) -> dict:
    """Per-object perturbations for one lap (lap 0 is the world as written).

    With ``path`` (the lap's camera centres, N×3) and ``clearance`` > 0, a movable object is
    not shifted into the robot's way: a shift that brings any part of it within
    ``clearance`` of the path is drawn again (up to MOVE_TRIES times, then the object stays
    where the file puts it, which the route planner has kept clear). The first draw comes
    from the same random stream as without a path, so a lap nothing blocks is unchanged."""
    states = {}
    rng = np.random.default_rng([seed, lap, 7])
    room = world["room"]["size"]
    for i, obj in enumerate(world["objects"]):
        st = {}
        if lap > 0 and moved_objects and obj.get("movable"):
            amp = obj.get("move", 0.25)
            st = dict(dx=float(rng.uniform(-amp, amp)), dy=float(rng.uniform(-amp, amp)),
                      dyaw=math.radians(float(rng.uniform(-25, 25))))
            if path is not None and clearance > 0:
                again = np.random.default_rng([seed, lap, 7, i])
                for _ in range(MOVE_TRIES):
                    if box_distance(object_boxes(obj, room, st), path).min() >= clearance:
                        break
                    st = dict(dx=float(again.uniform(-amp, amp)),
                              dy=float(again.uniform(-amp, amp)),
                              dyaw=math.radians(float(again.uniform(-25, 25))))
                else:
                    st = {}
        if obj["type"] == "door":
            st["open"] = bool(obj.get("open", False)) ^ (doors and obj.get("toggle", False)
                                                        and lap % 2 == 1)
        states[i] = st
    return states


def build_boxes(world: dict, states: dict) -> list[Box]:
    room = world["room"]["size"]
    boxes = []
    for i, obj in enumerate(world["objects"]):
        boxes += object_boxes(obj, room, states.get(i, {}))
    return boxes


def lap_lights(world: dict, lap: int, seed: int, change: bool = True) -> tuple[list[dict], float]:
    """Point lights and ambient level for one lap; from lap 1 on, intensity, position and colour
    change (another time of day, another lamp) when ``change`` is set."""
    rng = np.random.default_rng([seed, lap, 11])
    lights = []
    for L in world["lights"]:
        pos = np.array(L["at"], float)
        inten = float(L.get("intensity", 1.0))
        color = np.array(L.get("color", [1.0, 1.0, 1.0]), float)
        if lap > 0 and change:
            pos = pos + rng.uniform(-0.8, 0.8, 3) * np.array([1, 1, 0.1])
            inten *= float(rng.uniform(0.55, 1.35))
            color = color * (1 + rng.uniform(-0.12, 0.12, 3))
        lights.append(dict(at=pos, intensity=inten, color=color, falloff=float(L.get("falloff", 3.0))))
    ambient = float(world.get("ambient", 0.25))
    if lap > 0 and change:
        ambient *= float(rng.uniform(0.7, 1.3))
    return lights, ambient
