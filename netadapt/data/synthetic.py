"""Procedurally rendered indoor scenes: the package's built-in depth data set.

Each sample is a closed room (floor, four walls, ceiling) with a few pieces of furniture, rendered by a
vectorised numpy ray caster into an RGB image, a z-depth map in metres and a per-pixel class map.
Sample k of a split depends only on (seed, split, k), so it is the same in every process and, for one numpy
version, every machine: per-pixel work uses only IEEE-exact float32 operations (+ - * / sqrt floor min max).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from torch.utils.data import Dataset

from netadapt.errors import DataError

__all__ = [
    "CLASS_NAMES",
    "KINECT_FOV_DEG",
    "RENDERER_VERSION",
    "SPLIT_IDS",
    "SceneSample",
    "SyntheticScenes",
    "render_scene",
    "render_split_sample",
    "scene_seed",
]

# Bump whenever a change to this file changes any rendered pixel: it is part of the cache key.
RENDERER_VERSION = 1

CLASS_NAMES = ("floor", "wall", "ceiling", "box", "cylinder", "sphere")
FLOOR, WALL, CEILING, BOX, CYLINDER, SPHERE = range(len(CLASS_NAMES))

# Horizontal and vertical field of view of the Kinect v1 colour camera NYU Depth v2 was recorded with.
KINECT_FOV_DEG = (58.0, 45.0)

SPLIT_IDS = {"train": 0, "val": 1, "test": 2}

# The camera stays this far (metres, horizontally) from walls and furniture, about the Kinect's minimum range.
CAMERA_CLEARANCE = 0.5
# Metres squared added to a lamp's distance squared, so surfaces right next to it do not blow out.
LIGHT_SOFTENING = 1.5
# Fraction of a lamp's light that goes upwards, relative to straight down.
UPLIGHT = 0.3
# Side of the shared tileable noise image, in texels; must be a power of two (indices wrap with &).
NOISE_SIZE = 256
NOISE_SEED = 20240601


@dataclass(frozen=True)
class SceneSample:
    """One rendered view: rgb float32 [3,H,W] in [0,1], z-depth float32 [1,H,W] in metres, classes int64 [H,W]."""

    rgb: np.ndarray
    depth: np.ndarray
    classes: np.ndarray


# ----------------------------------------------------------------------------------------------------------
# Procedural textures
# ----------------------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def noise_image() -> np.ndarray:
    """A fixed tileable grey-level noise image in [0,1]: four octaves of smooth value noise."""
    rng = np.random.default_rng(NOISE_SEED)
    image = np.zeros((NOISE_SIZE, NOISE_SIZE), np.float32)
    total = 0.0
    for cells, amplitude in ((4, 0.5), (8, 0.25), (16, 0.15), (32, 0.1)):
        lattice = rng.random((cells, cells), dtype=np.float32)
        # Texel centres in lattice units; smoothstep weights hide the lattice, the modulo makes it tile.
        x = (np.arange(NOISE_SIZE, dtype=np.float32) + 0.5) * np.float32(cells / NOISE_SIZE)
        i0 = np.floor(x).astype(np.int64)
        f = x - i0
        f = f * f * (3 - 2 * f)
        i1 = (i0 + 1) % cells
        rows = lattice[i0] * (1 - f)[:, None] + lattice[i1] * f[:, None]
        image += amplitude * (rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :])
        total += amplitude
    image /= np.float32(total)
    image = (image - image.min()) / (image.max() - image.min())
    image.flags.writeable = False
    return image


@dataclass(frozen=True)
class Texture:
    """A procedural pattern blending two colours over 2D surface coordinates (s, t) in metres."""

    kind: str  # "solid", "stripes", "checkers" or "noise"
    colour_a: tuple[float, float, float]
    colour_b: tuple[float, float, float]
    scale: float  # metres per stripe period or checker cell; noise features are about 2 scales wide
    along_t: bool  # stripes vary along t instead of s
    duty: float  # fraction of a stripe period in colour_b
    offset: tuple[float, float]

    def weight(self, s: np.ndarray, t: np.ndarray) -> np.ndarray | None:
        """Blend weight in [0,1] of colour_b at each point, or None for a solid colour."""
        inv = np.float32(1.0 / self.scale)
        if self.kind == "stripes":
            x = (t if self.along_t else s) * inv + np.float32(self.offset[0])
            return ((x - np.floor(x)) < np.float32(self.duty)).astype(np.float32)
        if self.kind == "checkers":
            cells = np.floor(s * inv + np.float32(self.offset[0])) + np.floor(
                t * inv + np.float32(self.offset[1])
            )
            return cells - np.float32(2) * np.floor(cells * np.float32(0.5))
        if self.kind == "noise":
            # One noise image period spans 8 scales, so its coarsest octave has features about 2 scales wide.
            texels = np.float32(NOISE_SIZE / 8) * inv
            return sample_noise(
                s * texels + np.float32(self.offset[0]), t * texels + np.float32(self.offset[1])
            )
        return None


def sample_noise(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of the tileable noise image at texel coordinates (x, y)."""
    image = noise_image().ravel()
    mask = NOISE_SIZE - 1
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    i0 = x0.astype(np.int32) & mask  # & wraps negative coordinates too
    j0 = (y0.astype(np.int32) & mask) * NOISE_SIZE
    i1 = (i0 + 1) & mask
    j1 = (j0 + NOISE_SIZE) & (mask * NOISE_SIZE)
    top = lerp(image[j0 + i0], image[j0 + i1], fx)
    bottom = lerp(image[j1 + i0], image[j1 + i1], fx)
    return lerp(top, bottom, fy)


def lerp(a, b, weight):
    return a + (b - a) * weight


def hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    """Scalar HSV (all in [0,1]) to RGB."""
    i = int(h * 6.0) % 6
    f = h * 6.0 - math.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


# Per kind of surface: (hue range, saturation range, value range) of its base colour.
PALETTES = {
    "wall": ((0.0, 1.0), (0.0, 0.25), (0.45, 0.85)),
    "floor": ((0.03, 0.12), (0.2, 0.6), (0.2, 0.6)),
    "ceiling": ((0.0, 1.0), (0.0, 0.08), (0.65, 0.9)),
    "furniture": ((0.0, 1.0), (0.0, 0.8), (0.15, 0.85)),
}
TEXTURE_KINDS = ("solid", "stripes", "checkers", "noise")
# Per kind of surface: odds of each texture kind, in TEXTURE_KINDS order.
TEXTURE_ODDS = {
    "wall": (0.45, 0.2, 0.1, 0.25),
    "floor": (0.15, 0.35, 0.25, 0.25),
    "ceiling": (0.7, 0.1, 0.1, 0.1),
    "furniture": (0.35, 0.25, 0.15, 0.25),
}


def pick(rng: np.random.Generator, odds: Sequence[float]) -> int:
    """Index drawn with the given probabilities (which sum to 1)."""
    u, total = rng.random(), 0.0
    for i, p in enumerate(odds):
        total += p
        if u < total:
            return i
    return len(odds) - 1


def random_colour(rng: np.random.Generator, palette: str) -> tuple[float, float, float]:
    hue, sat, val = PALETTES[palette]
    return hsv_to_rgb(rng.uniform(*hue), rng.uniform(*sat), rng.uniform(*val))


def random_texture(rng: np.random.Generator, palette: str) -> Texture:
    """A texture of random kind, colours and scale (log-uniform 10 cm to 1 m) for one surface."""
    kind = TEXTURE_KINDS[pick(rng, TEXTURE_ODDS[palette])]
    colour_a = random_colour(rng, palette)
    if rng.random() < 0.7:  # a darker or lighter shade of the same colour
        factor = rng.uniform(0.55, 0.85) if rng.random() < 0.7 else rng.uniform(1.15, 1.4)
        colour_b = tuple(min(1.0, c * factor) for c in colour_a)
    else:
        colour_b = random_colour(rng, palette)
    scale = math.exp(rng.uniform(math.log(0.1), math.log(1.0)))  # finer patterns alias at a few metres
    offset = (rng.uniform(0, NOISE_SIZE), rng.uniform(0, NOISE_SIZE))
    return Texture(kind, colour_a, colour_b, scale, rng.random() < 0.5, rng.uniform(0.3, 0.7), offset)


# ----------------------------------------------------------------------------------------------------------
# Scene description
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Room:
    """An axis-aligned room: x in [-width/2, width/2], y (up) in [0, height], z in [0, depth]."""

    width: float
    height: float
    depth: float


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at position, turned by yaw about the vertical axis, then tilted by pitch (up > 0)."""

    position: tuple[float, float, float]
    yaw: float
    pitch: float

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit forward, right and up vectors in world coordinates."""
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        forward = np.array([cp * sy, sp, cp * cy])
        right = np.array([cy, 0.0, -sy])
        up = np.array([-sp * sy, cp, -sp * cy])  # forward x right
        return forward, right, up


def object_coords(u, v, w):
    """Texture coordinates (s, t) from object-local (u, v up, w): every face of a box gets a 2D pattern."""
    return u + w, v + np.float32(0.5) * (u - w)


@dataclass(frozen=True)
class Box:
    """A box standing on the floor, centred at (x, z), turned by yaw about the vertical axis."""

    x: float
    z: float
    half_x: float
    half_z: float
    height: float
    yaw: float
    texture: Texture | None
    class_id: int = BOX

    def footprint_radius(self) -> float:
        return math.hypot(self.half_x, self.half_z)

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        c, s = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        ex, ez = c * self.half_x + s * self.half_z, s * self.half_x + c * self.half_z
        return (self.x - ex, 0.0, self.z - ez), (self.x + ex, self.height, self.z + ez)

    def to_local(self, x, y, z):
        """World components (relative to the box centre for points) -> box frame."""
        c, s = np.float32(math.cos(self.yaw)), np.float32(math.sin(self.yaw))
        return c * x - s * z, y, s * x + c * z

    def intersect(self, origin, dx, dy, dz) -> np.ndarray:
        """Ray parameter of the first hit (inf where missed): slab method in the box frame."""
        half_y = self.height / 2
        ox, oy, oz = self.to_local(origin[0] - self.x, origin[1] - half_y, origin[2] - self.z)
        lx, ly, lz = self.to_local(dx, dy, dz)
        near, far = None, None
        for o, d, h in ((ox, lx, self.half_x), (oy, ly, half_y), (oz, lz, self.half_z)):
            inv = np.float32(1) / d
            t1, t2 = (np.float32(-h - o)) * inv, (np.float32(h - o)) * inv
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            near = lo if near is None else np.maximum(near, lo)
            far = hi if far is None else np.minimum(far, hi)
        return np.where((near <= far) & (near > 0), near, np.float32(np.inf))

    def surface(self, px, py, pz):
        """Outward normals and texture coordinates at hit points."""
        half_y = self.height / 2
        u, v, w = self.to_local(px - np.float32(self.x), py - np.float32(half_y), pz - np.float32(self.z))
        au, av, aw = (
            np.abs(u) * np.float32(1 / self.half_x),
            np.abs(v) * np.float32(1 / half_y),
            np.abs(w) * np.float32(1 / self.half_z),
        )
        on_u = (au >= av) & (au >= aw)
        on_v = ~on_u & (av >= aw)
        on_w = ~(on_u | on_v)
        lnx, lny, lnz = np.sign(u) * on_u, np.sign(v) * on_v, np.sign(w) * on_w
        c, s = np.float32(math.cos(self.yaw)), np.float32(math.sin(self.yaw))
        # The transpose of to_local's rotation takes the local normal back to the world frame.
        return (c * lnx + s * lnz, lny, c * lnz - s * lnx), object_coords(u, v, w)


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder standing on the floor, axis at (x, z)."""

    x: float
    z: float
    radius: float
    height: float
    texture: Texture | None
    class_id: int = CYLINDER

    def footprint_radius(self) -> float:
        return self.radius

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        r = self.radius
        return (self.x - r, 0.0, self.z - r), (self.x + r, self.height, self.z + r)

    def intersect(self, origin, dx, dy, dz) -> np.ndarray:
        """Ray parameter of the first hit on the side or the top cap (inf where missed)."""
        ox, oy, oz = origin[0] - self.x, origin[1], origin[2] - self.z
        a = dx * dx + dz * dz
        half_b = np.float32(ox) * dx + np.float32(oz) * dz
        disc = half_b * half_b - a * np.float32(ox * ox + oz * oz - self.radius * self.radius)
        t_side = (-half_b - np.sqrt(np.maximum(disc, 0))) / a
        y = np.float32(oy) + t_side * dy
        t = np.where(
            (disc >= 0) & (t_side > 0) & (y >= 0) & (y <= np.float32(self.height)), t_side, np.float32(np.inf)
        )
        if oy > self.height:  # the top cap is visible only from above it
            t_cap = np.float32(self.height - oy) / dy
            cx, cz = np.float32(ox) + t_cap * dx, np.float32(oz) + t_cap * dz
            on_cap = (t_cap > 0) & (cx * cx + cz * cz <= np.float32(self.radius * self.radius))
            t = np.where(on_cap, np.minimum(t, t_cap), t)
        return t

    def surface(self, px, py, pz):
        u, w = px - np.float32(self.x), pz - np.float32(self.z)
        on_side = py < np.float32(self.height * (1 - 1e-4))
        side = on_side * np.float32(1 / self.radius)
        return (u * side, np.float32(1) - on_side, w * side), object_coords(u, py, w)


@dataclass(frozen=True)
class Sphere:
    """A ball resting on the floor, centre at (x, radius, z)."""

    x: float
    z: float
    radius: float
    texture: Texture | None
    class_id: int = SPHERE

    def footprint_radius(self) -> float:
        return self.radius

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        r = self.radius
        return (self.x - r, 0.0, self.z - r), (self.x + r, 2 * r, self.z + r)

    def intersect(self, origin, dx, dy, dz) -> np.ndarray:
        ox, oy, oz = origin[0] - self.x, origin[1] - self.radius, origin[2] - self.z
        a = dx * dx + dy * dy + dz * dz
        half_b = np.float32(ox) * dx + np.float32(oy) * dy + np.float32(oz) * dz
        disc = half_b * half_b - a * np.float32(ox * ox + oy * oy + oz * oz - self.radius * self.radius)
        t = (-half_b - np.sqrt(np.maximum(disc, 0))) / a
        return np.where((disc >= 0) & (t > 0), t, np.float32(np.inf))

    def surface(self, px, py, pz):
        u, v, w = px - np.float32(self.x), py - np.float32(self.radius), pz - np.float32(self.z)
        inv_r = np.float32(1 / self.radius)
        return (u * inv_r, v * inv_r, w * inv_r), object_coords(u, v, w)


@dataclass(frozen=True)
class Light:
    """A point lamp; intensity times room height squared is its power (brighter lamps for taller rooms)."""

    position: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class Scene:
    """Everything render() needs: room, its six surface textures, furniture, lights and camera."""

    room: Room
    room_textures: tuple[Texture, ...]  # in surface id order: x-, x+, floor, ceiling, z-, z+
    furniture: tuple
    lights: tuple[Light, ...]
    ambient: float
    camera: Camera


# ----------------------------------------------------------------------------------------------------------
# Random scenes
# ----------------------------------------------------------------------------------------------------------


def sample_room(rng: np.random.Generator) -> tuple[Room, tuple[Texture, ...]]:
    """Room size and textures: one paint for all walls, sometimes a different accent wall."""
    room = Room(width=rng.uniform(3.0, 8.0), height=rng.uniform(2.4, 3.2), depth=rng.uniform(3.0, 10.0))
    wall = random_texture(rng, "wall")
    walls = [wall, wall, wall, wall]
    if rng.random() < 0.3:
        walls[int(rng.integers(4))] = random_texture(rng, "wall")
    floor, ceiling = random_texture(rng, "floor"), random_texture(rng, "ceiling")
    return room, (walls[0], walls[1], floor, ceiling, walls[2], walls[3])


def sample_camera(rng: np.random.Generator, room: Room) -> Camera:
    """A camera near one end of the room, looking at a random point in the far part of it."""
    half_w = room.width / 2 - CAMERA_CLEARANCE
    x = rng.uniform(-0.7, 0.7) * half_w
    z = rng.uniform(CAMERA_CLEARANCE, max(CAMERA_CLEARANCE, 0.25 * room.depth))
    target_x = rng.uniform(-0.8, 0.8) * half_w
    target_z = rng.uniform(0.6, 1.0) * room.depth
    yaw = math.atan2(target_x - x, target_z - z)
    pitch = math.radians(rng.uniform(-20.0, 10.0))
    return Camera(position=(x, rng.uniform(0.8, 1.8), z), yaw=yaw, pitch=pitch)


def sample_shape(rng: np.random.Generator, room: Room, x: float, z: float):
    """One untextured piece of furniture of random kind and size at (x, z)."""
    max_height = room.height - 0.4  # keeps furniture below the lamps
    kind = pick(rng, (0.5, 0.25, 0.25))
    if kind == 0:
        yaw = 0.0 if rng.random() < 0.5 else rng.uniform(0.0, math.pi / 2)
        height = rng.uniform(0.3, min(2.0, max_height))
        return Box(x, z, rng.uniform(0.2, 1.0), rng.uniform(0.2, 0.5), height, yaw, texture=None)
    if kind == 1:
        return Cylinder(x, z, rng.uniform(0.1, 0.45), rng.uniform(0.3, min(1.6, max_height)), texture=None)
    return Sphere(x, z, rng.uniform(0.15, 0.5), texture=None)


def against_wall(room: Room, box: Box) -> Box:
    """box moved back against the nearest side or far wall and squared up with it, like a cupboard."""
    gap = 0.02
    to_side = room.width / 2 - abs(box.x)
    if to_side < room.depth - box.z:
        x = math.copysign(room.width / 2 - box.half_z - gap, box.x)
        return dataclasses.replace(box, x=x, yaw=math.pi / 2)
    return dataclasses.replace(box, z=room.depth - box.half_z - gap, yaw=0.0)


def sample_furniture(rng: np.random.Generator, room: Room, camera: Camera) -> tuple:
    """3 to 8 non-overlapping textured pieces on the floor, mostly in front of the camera, none near it."""
    cam_x, _, cam_z = camera.position
    placed = []
    for _ in range(int(rng.integers(3, 9))):
        for _attempt in range(20):
            if rng.random() < 0.75:
                heading = camera.yaw + math.radians(rng.uniform(-35.0, 35.0))
                reach = rng.uniform(1.0, max(1.0, room.depth))
                x, z = cam_x + reach * math.sin(heading), cam_z + reach * math.cos(heading)
            else:
                x, z = rng.uniform(-room.width / 2, room.width / 2), rng.uniform(0.0, room.depth)
            shape = sample_shape(rng, room, x, z)
            if isinstance(shape, Box) and rng.random() < 0.4:
                shape = against_wall(room, shape)
            x, z, r = shape.x, shape.z, shape.footprint_radius()
            lo, hi = shape.bounds()
            inside = -room.width / 2 < lo[0] and hi[0] < room.width / 2 and 0 < lo[2] and hi[2] < room.depth
            clear_of_camera = math.hypot(x - cam_x, z - cam_z) > r + CAMERA_CLEARANCE
            clear_of_others = all(math.hypot(x - o.x, z - o.z) > r + o.footprint_radius() for o in placed)
            if inside and clear_of_camera and clear_of_others:
                placed.append(dataclasses.replace(shape, texture=random_texture(rng, "furniture")))
                break
    return tuple(placed)


def sample_lights(rng: np.random.Generator, room: Room) -> tuple[Light, ...]:
    """One or two lamps hanging below the ceiling, at least a metre from the walls where the room allows."""
    lights = []
    for _ in range(int(rng.integers(1, 3))):
        half_w = max(0.0, room.width / 2 - 1.0)
        position = (
            rng.uniform(-half_w, half_w),
            room.height - rng.uniform(0.3, 0.6),
            rng.uniform(1.0, room.depth - 1.0),
        )
        lights.append(Light(position, rng.uniform(0.4, 1.0)))
    return tuple(lights)


def sample_scene(rng: np.random.Generator) -> Scene:
    """A random furnished room, its lamps and a camera inside it."""
    room, room_textures = sample_room(rng)
    camera = sample_camera(rng, room)
    furniture = sample_furniture(rng, room, camera)
    lights = sample_lights(rng, room)
    return Scene(room, room_textures, furniture, lights, rng.uniform(0.3, 0.5), camera)


# ----------------------------------------------------------------------------------------------------------
# Ray casting and shading
# ----------------------------------------------------------------------------------------------------------


@lru_cache(maxsize=16)
def image_plane(height: int, width: int, fov_deg: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame x (right) per column and y (up) per row of each pixel centre on the z = 1 plane."""
    tan_x, tan_y = math.tan(math.radians(fov_deg[0] / 2)), math.tan(math.radians(fov_deg[1] / 2))
    xs = (((np.arange(width) + 0.5) * (2.0 / width) - 1.0) * tan_x).astype(np.float32)
    ys = ((1.0 - (np.arange(height) + 0.5) * (2.0 / height)) * tan_y).astype(np.float32)
    xs.flags.writeable = False
    ys.flags.writeable = False
    return xs, ys


def screen_rect(shape, origin, basis, xs: np.ndarray, ys: np.ndarray) -> tuple[slice, slice] | None:
    """Pixel rows and columns that can see shape (from its bounding box corners); None if behind the camera."""
    lo, hi = shape.bounds()
    corners = np.array([(a[0], b[1], c[2]) for a in (lo, hi) for b in (lo, hi) for c in (lo, hi)])
    camera_frame = (corners - np.array(origin)) @ np.stack(basis, axis=1)  # columns: forward, right, up
    zc = camera_frame[:, 0]
    if np.all(zc <= 0):
        return None
    if np.any(zc < 1e-3):  # straddles the camera plane: the projection is unbounded
        return slice(None), slice(None)
    xc, yc = camera_frame[:, 1] / zc, camera_frame[:, 2] / zc
    cols = np.searchsorted(xs, [xc.min(), xc.max()])
    rows = np.searchsorted(-ys, [-yc.max(), -yc.min()])
    return slice(max(rows[0] - 1, 0), rows[1] + 1), slice(max(cols[0] - 1, 0), cols[1] + 1)


def ray_directions(basis, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """World direction per pixel, scaled so its component along the optical axis is 1 (t is z-depth)."""
    forward, right, up = (v.astype(np.float32) for v in basis)
    return tuple((forward[a] + xs * right[a])[None, :] + ys[:, None] * up[a] for a in range(3))


def cast_room(room: Room, origin, dx, dy, dz) -> tuple[np.ndarray, np.ndarray]:
    """Depth and surface id (0 x-, 1 x+, 2 floor, 3 ceiling, 4 z-, 5 z+) where each ray leaves the room."""
    ox, oy, oz = (np.float32(c) for c in origin)
    half_w = np.float32(room.width / 2)
    to_x, to_y, to_z = dx > 0, dy > 0, dz > 0
    tx = np.where(to_x, half_w - ox, -half_w - ox) / dx
    ty = np.where(to_y, np.float32(room.height) - oy, -oy) / dy
    tz = np.where(to_z, np.float32(room.depth) - oz, -oz) / dz
    depth = np.minimum(np.minimum(tx, ty), tz)
    surface = np.where(depth == tx, to_x, np.where(depth == ty, 2 + to_y, 4 + to_z)).astype(np.uint8)
    return depth, surface


ROOM_NORMALS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
ROOM_CLASSES = (WALL, WALL, FLOOR, CEILING, WALL, WALL)


def room_surface(surface: int, px, py, pz):
    """Inward normal and texture coordinates (along, across) on one of the six room surfaces."""
    coords = ((pz, py), (pz, py), (px, pz), (px, pz), (px, py), (px, py))[surface]
    return tuple(np.float32(n) for n in ROOM_NORMALS[surface]), coords


def shade(scene: Scene, points, normals: np.ndarray, albedo: np.ndarray) -> np.ndarray:
    """Lambertian shading, quantised to 8-bit levels: albedo times (ambient + lamps with soft 1/d^2)."""
    light = np.full(points[0].shape, np.float32(scene.ambient), np.float32)
    for lamp in scene.lights:
        lx, ly, lz = (np.float32(c) - p for c, p in zip(lamp.position, points))
        cosine = normals[0] * lx
        cosine += normals[1] * ly
        cosine += normals[2] * lz
        np.maximum(cosine, 0, out=cosine)
        lx *= lx
        lx += ly * ly
        lx += lz * lz  # lx now holds the distance squared
        distance = np.sqrt(lx)
        cosine /= distance
        # A lamp shade: light going up is dimmed to UPLIGHT, so ceilings above lamps do not burn out.
        ly /= distance
        np.maximum(ly, 0, out=ly)
        ly *= np.float32(1 - UPLIGHT)
        ly += np.float32(UPLIGHT)
        cosine *= ly
        lx += np.float32(LIGHT_SOFTENING)
        cosine /= lx
        cosine *= np.float32(lamp.intensity * scene.room.height**2)
        light += cosine
    rgb = albedo * light
    np.minimum(rgb, 1, out=rgb)
    rgb *= np.float32(255)
    rgb += np.float32(0.5)
    # Both factors are non-negative, so the cast to uint8 rounds to the nearest level.
    return rgb.astype(np.uint8).astype(np.float32) * np.float32(1 / 255)


def shade_surfaces(scene: Scene, depth: np.ndarray, surface: np.ndarray, directions) -> np.ndarray:
    """RGB [3, N] of N pixels with their depth and surface id; grouped by surface, each group is one slice."""
    order = np.argsort(surface, kind="stable")  # a radix sort for uint8 ids
    starts = np.cumsum(np.bincount(surface, minlength=6 + len(scene.furniture)))
    t = depth[order]
    points = tuple(np.float32(o) + t * d[order] for o, d in zip(scene.camera.position, directions))
    normals = np.empty((3, t.size), np.float32)
    albedo = np.empty((3, t.size), np.float32)
    stop = 0
    for s, end in enumerate(starts):
        group, stop = slice(stop, end), end
        if group.start == group.stop:
            continue
        px, py, pz = (p[group] for p in points)
        if s < 6:
            normal, coords = room_surface(s, px, py, pz)
            texture = scene.room_textures[s]
        else:
            shape = scene.furniture[s - 6]
            normal, coords = shape.surface(px, py, pz)
            texture = shape.texture
        for axis in range(3):
            normals[axis, group] = normal[axis]
        weight = texture.weight(*coords)
        for channel in range(3):
            a, b = np.float32(texture.colour_a[channel]), np.float32(texture.colour_b[channel])
            if weight is None:
                albedo[channel, group] = a
            else:
                np.multiply(weight, b - a, out=albedo[channel, group])
                albedo[channel, group] += a
    shaded = shade(scene, points, normals, albedo)
    rgb = np.empty_like(shaded)
    for channel in range(3):
        view = rgb[channel]
        view[order] = shaded[channel]  # a 1D scatter is several times faster than rgb[:, order] = ...
    return rgb


def render(
    scene: Scene, height: int, width: int, fov_deg: tuple[float, float] = KINECT_FOV_DEG
) -> SceneSample:
    """Ray-cast one view of scene; every ray hits the closed room, so every pixel has a depth."""
    xs, ys = image_plane(height, width, tuple(fov_deg))
    origin, basis = scene.camera.position, scene.camera.basis()
    with np.errstate(divide="ignore", invalid="ignore"):
        dx, dy, dz = ray_directions(basis, xs, ys)
        depth, surface = cast_room(scene.room, origin, dx, dy, dz)
        for k, shape in enumerate(scene.furniture):
            rect = screen_rect(shape, origin, basis, xs, ys)
            if rect is None:
                continue
            t = shape.intersect(origin, dx[rect], dy[rect], dz[rect])
            closer = t < depth[rect]
            depth[rect] = np.where(closer, t, depth[rect])
            surface[rect] = np.where(closer, np.uint8(6 + k), surface[rect])
        rgb = shade_surfaces(scene, depth.ravel(), surface.ravel(), (dx.ravel(), dy.ravel(), dz.ravel()))
    surface_classes = np.array(ROOM_CLASSES + tuple(s.class_id for s in scene.furniture), np.int64)
    return SceneSample(
        rgb=rgb.reshape(3, height, width),
        depth=depth.reshape(1, height, width),
        classes=surface_classes[surface],
    )


def render_scene(
    rng: np.random.Generator | int | Sequence[int],
    height: int,
    width: int,
    fov_deg: tuple[float, float] = KINECT_FOV_DEG,
) -> SceneSample:
    """Draw a random scene from rng (a Generator, or seed entropy for one) and render it at height x width.

    The image always spans fov_deg (horizontal, vertical), like a Kinect frame resized to the output size,
    so pixels are square only when width / height matches the aspect of the field of view (4:3 for Kinect).
    """
    return render(sample_scene(np.random.default_rng(rng)), height, width, fov_deg)


# ----------------------------------------------------------------------------------------------------------
# Data set
# ----------------------------------------------------------------------------------------------------------


def check_split(split: str) -> int:
    """Split id of split, or DataError naming the allowed values."""
    if split not in SPLIT_IDS:
        raise DataError(f"synthetic split {split!r} is not one of 'train', 'val', 'test'; use one of those")
    return SPLIT_IDS[split]


def scene_seed(seed: int, split: str, index: int) -> tuple[int, int, int]:
    """Seed entropy of sample index of split; distinct split ids keep the splits' random streams disjoint."""
    return (seed, check_split(split), index)


def render_split_sample(seed: int, split: str, index: int, height: int, width: int) -> SceneSample:
    """Sample index of split, identical in every process and machine."""
    return render_scene(scene_seed(seed, split, index), height, width)


# A held-out split is read in full at every evaluation (NetAdapt scores every proposal on val), so a data set keeps
# the items of one it has rendered, up to this many bytes; the rest of a larger split is rendered each time. Train
# samples are drawn at random and are not kept.
HELD_OUT_MEMORY_BYTES = 256 * 2**20


class SyntheticScenes(Dataset):
    """num_samples rendered rooms of one split: (rgb [3,H,W], depth [1,H,W]) or (rgb, classes [H,W]) pairs.

    Items of the val and test splits are kept in memory once rendered (up to HELD_OUT_MEMORY_BYTES)."""

    def __init__(
        self,
        split: str,
        size: tuple[int, int],
        num_samples: int,
        seed: int = 0,
        return_classes: bool = False,
        cache_dir: str | None = None,
    ):
        check_split(split)
        if len(size) != 2 or not all(isinstance(n, int) and n > 0 for n in size):
            raise DataError(
                f"synthetic size {size!r} is not (height, width) in positive ints; use e.g. (224, 224)"
            )
        if not isinstance(num_samples, int) or num_samples < 0:
            raise DataError(f"synthetic num_samples {num_samples!r} is not a non-negative int; use e.g. 1000")
        if not isinstance(seed, int) or seed < 0:
            raise DataError(f"synthetic seed {seed!r} is not a non-negative int; use e.g. 0")
        self.split = split
        self.size = (size[0], size[1])
        self.num_samples = num_samples
        self.seed = seed
        self.return_classes = return_classes
        self.cache_dir = cache_dir
        if cache_dir is not None:
            os.makedirs(cache_dir, exist_ok=True)
        self._kept: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._kept_bytes = 0

    def __len__(self) -> int:
        return self.num_samples

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        if not 0 <= index < self.num_samples:
            raise IndexError(f"synthetic {self.split} index {index} is out of range [0, {self.num_samples})")
        index = int(index)
        if index in self._kept:
            rgb, target = self._kept[index]
            return torch.from_numpy(rgb.copy()), torch.from_numpy(target.copy())
        sample = self.sample(index)
        target = sample.classes if self.return_classes else sample.depth
        size = sample.rgb.nbytes + target.nbytes
        if self.split != "train" and self._kept_bytes + size <= HELD_OUT_MEMORY_BYTES:
            self._kept[index] = (sample.rgb.copy(), target.copy())
            self._kept_bytes += size
        return torch.from_numpy(sample.rgb), torch.from_numpy(target)

    def sample(self, index: int) -> SceneSample:
        """Rendered sample index, read from or written to the cache when there is one."""
        if self.cache_dir is None:
            return render_split_sample(self.seed, self.split, index, *self.size)
        path = self.cache_path(index)
        if os.path.exists(path):
            return load_sample(path, self.size)
        sample = render_split_sample(self.seed, self.split, index, *self.size)
        save_sample(path, sample)
        return sample

    def cache_path(self, index: int) -> str:
        """Cache file of sample index; its name holds every input that changes the sample's pixels."""
        height, width = self.size
        name = f"synthetic-v{RENDERER_VERSION}-seed{self.seed}-{self.split}-{height}x{width}-{index:07d}.npz"
        return os.path.join(self.cache_dir, name)


def save_sample(path: str, sample: SceneSample) -> None:
    """Write sample to path atomically, so concurrent readers never see a partial file."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path) or ".", prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, rgb=sample.rgb, depth=sample.depth, classes=sample.classes)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a cache is an ordinary shared file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_sample(path: str, size: tuple[int, int]) -> SceneSample:
    """Read a cached sample, checking that it holds the arrays render() gives."""
    expected = {
        "rgb": ((3, *size), np.float32),
        "depth": ((1, *size), np.float32),
        "classes": (size, np.int64),
    }
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in expected}
    except Exception as exc:
        raise DataError(
            f"synthetic cache file {path} is unreadable ({exc}); delete it to render it again"
        ) from exc
    for key, (shape, dtype) in expected.items():
        found = arrays[key]
        if found.shape != tuple(shape) or found.dtype != dtype:
            raise DataError(
                f"synthetic cache file {path} has {key} {found.dtype}{list(found.shape)}, "
                f"expected {np.dtype(dtype)}{list(shape)}; delete it to render it again"
            )
    return SceneSample(**arrays)
