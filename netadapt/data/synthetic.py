"""Procedurally rendered indoor scenes: the package's built-in depth data set.

Each sample is a closed room (floor, four walls, ceiling) with a few pieces of furniture, rendered by a
vectorised numpy ray caster into an RGB image, a z-depth map in metres and a per-pixel class map.
Sample k of a split depends only on (seed, split, k), so it is the same in every process and machine.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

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

# Keeps the camera this far (metres, horizontally) from walls and furniture, like the Kinect's minimum range.
CAMERA_CLEARANCE = 0.5
NOISE_LATTICE = 16


@dataclass(frozen=True)
class SceneSample:
    """One rendered view: rgb float32 [3,H,W] in [0,1], z-depth float32 [1,H,W] in metres, classes int64 [H,W]."""

    rgb: np.ndarray
    depth: np.ndarray
    classes: np.ndarray


# ----------------------------------------------------------------------------------------------------------
# Scene description
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Texture:
    """A procedural pattern blending two colours, evaluated at surface-local 3D coordinates in metres."""

    kind: str  # "solid", "stripes", "checkers" or "noise"
    colour_a: tuple[float, float, float]
    colour_b: tuple[float, float, float]
    scale: float
    axis: int
    duty: float
    phase: tuple[float, float, float]
    lattice: np.ndarray | None

    def pattern(self, u: np.ndarray, v: np.ndarray | float, w: np.ndarray | float) -> np.ndarray:
        """Blend weight in [0,1] of colour_b at each point (u, v, w)."""
        coords = (u, v, w)
        if self.kind == "stripes":
            x = coords[self.axis] / self.scale + self.phase[0]
            return ((x - np.floor(x)) < self.duty).astype(np.float32)
        if self.kind == "checkers":
            cells = sum(np.floor(c / self.scale + p) for c, p in zip(coords, self.phase))
            return (cells - 2.0 * np.floor(cells * 0.5)).astype(np.float32)
        if self.kind == "noise":
            coarse = value_noise(self.lattice, u, v, w, 1.0 / self.scale, self.phase)
            fine = value_noise(self.lattice, u, v, w, 3.0 / self.scale, self.phase)
            return np.float32(0.7) * coarse + np.float32(0.3) * fine
        return np.zeros(np.shape(u), np.float32)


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
        up = np.cross(forward, right)
        return forward, right, up


@dataclass(frozen=True)
class Box:
    """A box standing on the floor, centred at (x, z), turned by yaw about the vertical axis."""

    x: float
    z: float
    half_x: float
    half_z: float
    height: float
    yaw: float
    texture: Texture
    class_id: int = BOX

    def footprint_radius(self) -> float:
        return math.hypot(self.half_x, self.half_z)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c, s = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        ex, ez = c * self.half_x + s * self.half_z, s * self.half_x + c * self.half_z
        return np.array([self.x - ex, 0.0, self.z - ez]), np.array([self.x + ex, self.height, self.z + ez])

    def to_local(self, x, y, z):
        """World point or direction components -> box frame (origin at the box centre when points)."""
        c, s = np.float32(math.cos(self.yaw)), np.float32(math.sin(self.yaw))
        return c * x - s * z, y, s * x + c * z

    def intersect(self, origin, dx, dy, dz) -> np.ndarray:
        """Ray parameter of the first hit (inf where missed), slab method in the box frame."""
        ox, oy, oz = self.to_local(origin[0] - self.x, origin[1] - self.height / 2, origin[2] - self.z)
        lx, ly, lz = self.to_local(dx, dy, dz)
        near, far = None, None
        for o, d, h in ((ox, lx, self.half_x), (oy, ly, self.height / 2), (oz, lz, self.half_z)):
            inv = np.float32(1.0) / d
            t1, t2 = (-h - o) * inv, (h - o) * inv
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            near = lo if near is None else np.maximum(near, lo)
            far = hi if far is None else np.minimum(far, hi)
        return np.where((near <= far) & (near > 0), near, np.float32(np.inf))

    def surface(self, px, py, pz):
        """Normals and texture coordinates at hit points."""
        u, v, w = self.to_local(px - np.float32(self.x), py - np.float32(self.height / 2), pz - np.float32(self.z))
        au, av, aw = np.abs(u) / self.half_x, np.abs(v) / (self.height / 2), np.abs(w) / self.half_z
        on_u = (au >= av) & (au >= aw)
        on_v = ~on_u & (av >= aw)
        lnx = np.where(on_u, np.sign(u), 0).astype(np.float32)
        lny = np.where(on_v, np.sign(v), 0).astype(np.float32)
        lnz = np.where(~on_u & ~on_v, np.sign(w), 0).astype(np.float32)
        c, s = np.float32(math.cos(self.yaw)), np.float32(math.sin(self.yaw))
        # Inverse rotation of to_local takes the local normal back to the world frame.
        return (c * lnx + s * lnz, lny, -s * lnx + c * lnz), (u, v, w)


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder standing on the floor, axis at (x, z)."""

    x: float
    z: float
    radius: float
    height: float
    texture: Texture
    class_id: int = CYLINDER

    def footprint_radius(self) -> float:
        return self.radius

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius
        return np.array([self.x - r, 0.0, self.z - r]), np.array([self.x + r, self.height, self.z + r])

    def intersect(self, origin, dx, dy, dz) -> np.ndarray:
        """Ray parameter of the first hit on the side or the top cap (inf where missed)."""
        ox, oy, oz = origin[0] - self.x, origin[1], origin[2] - self.z
        a = dx * dx + dz * dz
        half_b = ox * dx + oz * dz
        c = np.float32(ox * ox + oz * oz - self.radius * self.radius)
        disc = half_b * half_b - a * c
        t_side = (-half_b - np.sqrt(np.maximum(disc, 0))) / a
        y = oy + t_side * dy
        hit = (disc >= 0) & (t_side > 0) & (y >= 0) & (y <= self.height)
        t = np.where(hit, t_side, np.float32(np.inf))
        if oy > self.height:  # the top cap is visible only from above it
            t_cap = np.float32(self.height - oy) / dy
            cx, cz = ox + t_cap * dx, oz + t_cap * dz
            on_cap = (t_cap > 0) & (cx * cx + cz * cz <= self.radius * self.radius)
            t = np.where(on_cap, np.minimum(t, t_cap), t)
        return t

    def surface(self, px, py, pz):
        u, w = px - np.float32(self.x), pz - np.float32(self.z)
        on_cap = py >= np.float32(self.height * (1 - 1e-4))
        inv_r = np.float32(1.0 / self.radius)
        nx = np.where(on_cap, 0, u * inv_r).astype(np.float32)
        ny = on_cap.astype(np.float32)
        nz = np.where(on_cap, 0, w * inv_r).astype(np.float32)
        return (nx, ny, nz), (u, py, w)


@dataclass(frozen=True)
class Sphere:
    """A ball resting on the floor, centre at (x, radius, z)."""

    x: float
    z: float
    radius: float
    texture: Texture
    class_id: int = SPHERE

    def footprint_radius(self) -> float:
        return self.radius

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius
        return np.array([self.x - r, 0.0, self.z - r]), np.array([self.x + r, 2 * r, self.z + r])

    def intersect(self, origin, dx, dy, dz) -> np.ndarray:
        ox, oy, oz = origin[0] - self.x, origin[1] - self.radius, origin[2] - self.z
        a = dx * dx + dy * dy + dz * dz
        half_b = ox * dx + oy * dy + oz * dz
        c = np.float32(ox * ox + oy * oy + oz * oz - self.radius * self.radius)
        disc = half_b * half_b - a * c
        t = (-half_b - np.sqrt(np.maximum(disc, 0))) / a
        return np.where((disc >= 0) & (t > 0), t, np.float32(np.inf))

    def surface(self, px, py, pz):
        u, v, w = px - np.float32(self.x), py - np.float32(self.radius), pz - np.float32(self.z)
        inv_r = np.float32(1.0 / self.radius)
        return (u * inv_r, v * inv_r, w * inv_r), (u, v, w)


@dataclass(frozen=True)
class Light:
    """A point light; intensity is the irradiance it gives a facing surface 1 m away."""

    position: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class Scene:
    """Everything render() needs: room, its six surface textures, furniture, lights and camera."""

    room: Room
    room_textures: tuple[Texture, ...]  # x-, x+, floor, ceiling, z-, z+
    furniture: tuple
    lights: tuple[Light, ...]
    ambient: float
    camera: Camera


# ----------------------------------------------------------------------------------------------------------
# Procedural textures
# ----------------------------------------------------------------------------------------------------------


def value_noise(lattice: np.ndarray, u, v, w, frequency: float, phase) -> np.ndarray:
    """Smooth 3D value noise in [0,1]: trilinear blend of random lattice values, wrapping every 16 cells."""
    n = NOISE_LATTICE
    coords = [np.asarray(c, np.float32) * np.float32(frequency) + np.float32(p * n) for c, p in zip((u, v, w), phase)]
    cells = [np.floor(c) for c in coords]
    fracs = [c - f for c, f in zip(coords, cells)]
    weights = [f * f * (np.float32(3) - np.float32(2) * f) for f in fracs]  # smoothstep hides the lattice
    index = [f.astype(np.int64) % n for f in cells]
    flat = lattice.ravel()
    result = 0
    for corner in range(8):
        bits = [(corner >> axis) & 1 for axis in range(3)]
        i, j, k = [(ix + b) % n for ix, b in zip(index, bits)]
        weight = 1
        for b, wt in zip(bits, weights):
            weight = weight * (wt if b else np.float32(1) - wt)
        result = result + weight * flat[(i * n + j) * n + k]
    return np.broadcast_to(result, np.broadcast_shapes(*(np.shape(c) for c in coords))).astype(np.float32)


def hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    """Scalar HSV (all in [0,1]) to RGB."""
    i = int(h * 6.0) % 6
    f = h * 6.0 - math.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


# Per surface class: (hue range, saturation range, value range) of the base colour.
PALETTES = {
    "wall": ((0.0, 1.0), (0.0, 0.25), (0.55, 0.95)),
    "floor": ((0.03, 0.12), (0.2, 0.6), (0.25, 0.7)),
    "ceiling": ((0.0, 1.0), (0.0, 0.08), (0.75, 0.95)),
    "furniture": ((0.0, 1.0), (0.0, 0.8), (0.15, 0.9)),
}
# Per surface class: probabilities of solid, stripes, checkers, noise.
TEXTURE_ODDS = {
    "wall": (0.45, 0.2, 0.1, 0.25),
    "floor": (0.15, 0.35, 0.25, 0.25),
    "ceiling": (0.7, 0.1, 0.1, 0.1),
    "furniture": (0.35, 0.25, 0.15, 0.25),
}
TEXTURE_KINDS = ("solid", "stripes", "checkers", "noise")


def random_colour(rng: np.random.Generator, palette: str) -> tuple[float, float, float]:
    hue, sat, val = PALETTES[palette]
    return hsv_to_rgb(rng.uniform(*hue), rng.uniform(*sat), rng.uniform(*val))


def random_texture(rng: np.random.Generator, palette: str, stripe_axes: Sequence[int]) -> Texture:
    """A texture for one surface; stripe_axes are the coordinates along which stripes may vary."""
    kind = TEXTURE_KINDS[int(rng.choice(4, p=TEXTURE_ODDS[palette]))]
    colour_a = random_colour(rng, palette)
    if rng.random() < 0.7:  # a darker or lighter shade of the same colour
        factor = rng.uniform(0.55, 0.85) if rng.random() < 0.7 else rng.uniform(1.15, 1.4)
        colour_b = tuple(min(1.0, c * factor) for c in colour_a)
    else:
        colour_b = random_colour(rng, palette)
    scale = math.exp(rng.uniform(math.log(0.05), math.log(1.0)))
    axis = int(stripe_axes[int(rng.integers(len(stripe_axes)))])
    duty = rng.uniform(0.3, 0.7)
    phase = tuple(float(x) for x in rng.random(3))
    lattice = rng.random((NOISE_LATTICE,) * 3, dtype=np.float32) if kind == "noise" else None
    return Texture(kind, colour_a, colour_b, scale, axis, duty, phase, lattice)


# ----------------------------------------------------------------------------------------------------------
# Random scenes
# ----------------------------------------------------------------------------------------------------------


def sample_room(rng: np.random.Generator) -> tuple[Room, tuple[Texture, ...]]:
    room = Room(width=rng.uniform(3.0, 8.0), height=rng.uniform(2.4, 3.2), depth=rng.uniform(3.0, 10.0))
    wall = random_texture(rng, "wall", stripe_axes=(1,))
    textures = [wall] * 6
    if rng.random() < 0.3:  # an accent wall
        textures[int(rng.choice([0, 1, 4, 5]))] = random_texture(rng, "wall", stripe_axes=(1,))
    # Wall texture coordinates are (along the wall, height, 0), see render(); floor/ceiling are (x, z, 0).
    for i, w in enumerate(textures):
        if i in (0, 1, 4, 5) and w.kind == "stripes":
            textures[i] = Texture(w.kind, w.colour_a, w.colour_b, w.scale, 0, w.duty, w.phase, w.lattice)
    textures[2] = random_texture(rng, "floor", stripe_axes=(0, 1))
    textures[3] = random_texture(rng, "ceiling", stripe_axes=(0, 1))
    return room, tuple(textures)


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
    """One piece of furniture of random kind and size at (x, z)."""
    texture = random_texture(rng, "furniture", stripe_axes=(0, 1, 2))
    max_height = room.height - 0.4  # keeps furniture below the lights
    kind = rng.choice(3, p=(0.5, 0.25, 0.25))
    if kind == 0:
        yaw = 0.0 if rng.random() < 0.5 else rng.uniform(0.0, math.pi / 2)
        height = rng.uniform(0.3, min(2.0, max_height))
        return Box(x, z, rng.uniform(0.2, 1.0), rng.uniform(0.2, 0.5), height, yaw, texture)
    if kind == 1:
        return Cylinder(x, z, rng.uniform(0.1, 0.45), rng.uniform(0.3, min(1.6, max_height)), texture)
    return Sphere(x, z, rng.uniform(0.15, 0.5), texture)


def sample_furniture(rng: np.random.Generator, room: Room, camera: Camera) -> tuple:
    """3 to 8 non-overlapping pieces on the floor, mostly in front of the camera, none near it."""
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
            r = shape.footprint_radius()
            inside = abs(x) + r < room.width / 2 - 0.02 and r + 0.02 < z < room.depth - r - 0.02
            clear_of_camera = math.hypot(x - cam_x, z - cam_z) > r + CAMERA_CLEARANCE
            clear_of_others = all(math.hypot(x - o.x, z - o.z) > r + o.footprint_radius() for o in placed)
            if inside and clear_of_camera and clear_of_others:
                placed.append(shape)
                break
    return tuple(placed)


def sample_lights(rng: np.random.Generator, room: Room) -> tuple[Light, ...]:
    lights = []
    for _ in range(int(rng.integers(1, 3))):
        position = (
            rng.uniform(-0.4, 0.4) * room.width,
            room.height - rng.uniform(0.05, 0.3),
            rng.uniform(0.1, 0.9) * room.depth,
        )
        lights.append(Light(position, rng.uniform(1.5, 3.0) * room.height * room.height))
    return tuple(lights)


def sample_scene(rng: np.random.Generator) -> Scene:
    """A random furnished room, its lights and a camera inside it."""
    room, room_textures = sample_room(rng)
    camera = sample_camera(rng, room)
    furniture = sample_furniture(rng, room, camera)
    lights = sample_lights(rng, room)
    return Scene(room, room_textures, furniture, lights, rng.uniform(0.12, 0.25), camera)


# ----------------------------------------------------------------------------------------------------------
# Ray casting and shading
# ----------------------------------------------------------------------------------------------------------


@lru_cache(maxsize=16)
def image_plane(height: int, width: int, fov_deg: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame x (right) per column and y (up) per row of each pixel centre on the z = 1 plane."""
    tan_x, tan_y = math.tan(math.radians(fov_deg[0] / 2)), math.tan(math.radians(fov_deg[1] / 2))
    xs = ((np.arange(width) + 0.5) * (2.0 / width) - 1.0) * tan_x
    ys = (1.0 - (np.arange(height) + 0.5) * (2.0 / height)) * tan_y
    xs, ys = xs.astype(np.float32), ys.astype(np.float32)
    xs.flags.writeable = False
    ys.flags.writeable = False
    return xs, ys


def screen_rect(shape, camera: Camera, xs: np.ndarray, ys: np.ndarray) -> tuple[slice, slice] | None:
    """Pixel rows and columns that can see shape (from its bounding box corners); None if behind the camera."""
    lo, hi = shape.bounds()
    corners = np.array([[a[0], b[1], c[2]] for a in (lo, hi) for b in (lo, hi) for c in (lo, hi)])
    forward, right, up = camera.basis()
    rel = corners - np.array(camera.position)
    zc = rel @ forward
    if np.all(zc <= 0):
        return None
    if np.any(zc < 1e-3):  # straddles the camera plane: projection is unbounded
        return slice(None), slice(None)
    xc, yc = (rel @ right) / zc, (rel @ up) / zc
    cols = np.searchsorted(xs, [xc.min(), xc.max()])
    rows = np.searchsorted(-ys, [-yc.max(), -yc.min()])
    return slice(max(rows[0] - 1, 0), rows[1] + 1), slice(max(cols[0] - 1, 0), cols[1] + 1)


def ray_directions(camera: Camera, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """World direction per pixel, scaled so its component along the optical axis is 1 (t is z-depth)."""
    forward, right, up = (v.astype(np.float32) for v in camera.basis())
    return tuple(forward[a] + xs[None, :] * right[a] + ys[:, None] * up[a] for a in range(3))


def cast_room(room: Room, origin, dx, dy, dz) -> tuple[np.ndarray, np.ndarray]:
    """Depth and surface id (0 x-, 1 x+, 2 floor, 3 ceiling, 4 z-, 5 z+) where each ray leaves the room."""
    ox, oy, oz = (np.float32(c) for c in origin)
    half_w = np.float32(room.width / 2)
    tx = np.where(dx > 0, half_w - ox, -half_w - ox) / dx
    ty = np.where(dy > 0, np.float32(room.height) - oy, -oy) / dy
    tz = np.where(dz > 0, np.float32(room.depth) - oz, -oz) / dz
    on_x = (tx <= ty) & (tx <= tz)
    on_y = ~on_x & (ty <= tz)
    surface = np.where(on_x, dx > 0, np.where(on_y, 2 + (dy > 0), 4 + (dz > 0))).astype(np.int64)
    return np.minimum(np.minimum(tx, ty), tz), surface


def room_surface(room: Room, surface: int, px, py, pz):
    """Inward normal and texture coordinates (along, across, 0) on one of the six room surfaces."""
    normal = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)][surface]
    coords = [(pz, py), (pz, py), (px, pz), (px, pz), (px, py), (px, py)][surface]
    return tuple(np.float32(n) for n in normal), (coords[0], coords[1], 0.0)


def shade(scene: Scene, px, py, pz, nx, ny, nz, albedo: np.ndarray) -> np.ndarray:
    """Lambertian shading: albedo times (ambient + sum of point lights with inverse-square falloff)."""
    light = np.full(px.shape, np.float32(scene.ambient), np.float32)
    for lamp in scene.lights:
        lx, ly, lz = (np.float32(c) - p for c, p in zip(lamp.position, (px, py, pz)))
        dist2 = lx * lx + ly * ly + lz * lz
        cosine = np.maximum(nx * lx + ny * ly + nz * lz, 0) / np.sqrt(dist2)
        light += np.float32(lamp.intensity) * cosine / (dist2 + np.float32(1.0))
    rgb = np.clip(albedo * light, 0, 1)
    return np.floor(rgb * np.float32(255) + np.float32(0.5)) * np.float32(1 / 255)  # 8-bit, like a camera


def render(scene: Scene, height: int, width: int, fov_deg: tuple[float, float] = KINECT_FOV_DEG) -> SceneSample:
    """Ray-cast one view of scene; every ray hits the closed room, so every pixel has depth."""
    xs, ys = image_plane(height, width, tuple(fov_deg))
    origin = scene.camera.position
    with np.errstate(divide="ignore", invalid="ignore"):
        dx, dy, dz = ray_directions(scene.camera, xs, ys)
        depth, surface = cast_room(scene.room, origin, dx, dy, dz)
        for k, shape in enumerate(scene.furniture):
            rect = screen_rect(shape, scene.camera, xs, ys)
            if rect is None:
                continue
            t = shape.intersect(origin, dx[rect], dy[rect], dz[rect])
            closer = t < depth[rect]
            depth[rect] = np.where(closer, t, depth[rect])
            surface[rect] = np.where(closer, 6 + k, surface[rect])

        flat = surface.ravel()
        px, py, pz = (np.float32(o) + depth.ravel() * d.ravel() for o, d in zip(origin, (dx, dy, dz)))
        normals = np.zeros((3, flat.size), np.float32)
        albedo = np.zeros((3, flat.size), np.float32)
        classes = np.empty(flat.size, np.int64)
        for s in range(6 + len(scene.furniture)):
            idx = np.flatnonzero(flat == s)
            if idx.size == 0:
                continue
            sx, sy, sz = px[idx], py[idx], pz[idx]
            if s < 6:
                normal, coords = room_surface(scene.room, s, sx, sy, sz)
                texture = scene.room_textures[s]
                classes[idx] = (WALL, WALL, FLOOR, CEILING, WALL, WALL)[s]
            else:
                shape = scene.furniture[s - 6]
                normal, coords = shape.surface(sx, sy, sz)
                texture = shape.texture
                classes[idx] = shape.class_id
            for axis in range(3):
                normals[axis, idx] = normal[axis]
            weight = texture.pattern(*coords)
            for channel in range(3):
                a, b = np.float32(texture.colour_a[channel]), np.float32(texture.colour_b[channel])
                albedo[channel, idx] = a + (b - a) * weight
        rgb = shade(scene, px, py, pz, normals[0], normals[1], normals[2], albedo)
    return SceneSample(
        rgb=rgb.reshape(3, height, width),
        depth=depth.reshape(1, height, width),
        classes=classes.reshape(height, width),
    )


def render_scene(
    rng: np.random.Generator | int | Sequence[int],
    height: int,
    width: int,
    fov_deg: tuple[float, float] = KINECT_FOV_DEG,
) -> SceneSample:
    """Draw a random scene from rng (a Generator, or a seed for one) and render it at height x width.

    The image always spans fov_deg (horizontal, vertical), like a Kinect frame resized to the output size,
    so pixels are not square unless width / height matches the aspect of the field of view.
    """
    return render(sample_scene(np.random.default_rng(rng)), height, width, fov_deg)


# ----------------------------------------------------------------------------------------------------------
# Data set
# ----------------------------------------------------------------------------------------------------------


def check_split(split: str) -> int:
    """Split id for split, or DataError naming the allowed values."""
    if split not in SPLIT_IDS:
        raise DataError(f"synthetic split {split!r} is not one of 'train', 'val', 'test'; use one of those")
    return SPLIT_IDS[split]


def scene_seed(seed: int, split: str, index: int) -> tuple[int, int, int]:
    """Seed entropy of sample index of split: distinct split ids keep the splits disjoint."""
    return (seed, check_split(split), index)


def render_split_sample(seed: int, split: str, index: int, height: int, width: int) -> SceneSample:
    """Sample index of split, identical in every process and machine."""
    return render_scene(scene_seed(seed, split, index), height, width)


class SyntheticScenes(Dataset):
    """num_samples rendered rooms of one split: (rgb [3,H,W], depth [1,H,W]) or (rgb, classes [H,W]) pairs."""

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
            raise DataError(f"synthetic size {size!r} is not (height, width) of positive ints; use e.g. (224, 224)")
        if not isinstance(num_samples, int) or num_samples < 0:
            raise DataError(f"synthetic num_samples {num_samples!r} is not a non-negative int; use e.g. 1000")
        if not isinstance(seed, int) or seed < 0:
            raise DataError(f"synthetic seed {seed!r} is not a non-negative int; use e.g. 0")
        self.split = split
        self.size = (int(size[0]), int(size[1]))
        self.num_samples = num_samples
        self.seed = seed
        self.return_classes = return_classes
        self.cache_dir = cache_dir
        if cache_dir is not None:
            os.makedirs(cache_dir, exist_ok=True)

    def __len__(self) -> int:
        return self.num_samples

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        if not 0 <= index < self.num_samples:
            raise IndexError(f"synthetic {self.split} index {index} out of range [0, {self.num_samples})")
        sample = self.sample(int(index))
        target = sample.classes if self.return_classes else sample.depth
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
        """Cache file of sample index: the name holds every input that changes its pixels."""
        height, width = self.size
        name = f"synthetic-v{RENDERER_VERSION}-seed{self.seed}-{self.split}-{height}x{width}-{index:07d}.npz"
        return os.path.join(self.cache_dir, name)


def save_sample(path: str, sample: SceneSample) -> None:
    """Write sample to path atomically, so concurrent readers never see a partial file."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path) or ".", prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, rgb=sample.rgb, depth=sample.depth, classes=sample.classes)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_sample(path: str, size: tuple[int, int]) -> SceneSample:
    """Read a cached sample, checking it holds the arrays render() would give."""
    expected = {"rgb": ((3, *size), np.float32), "depth": ((1, *size), np.float32), "classes": (size, np.int64)}
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in expected}
    except Exception as exc:
        raise DataError(f"synthetic cache file {path} is unreadable ({exc}); delete it to render it again")
    for key, (shape, dtype) in expected.items():
        if arrays[key].shape != tuple(shape) or arrays[key].dtype != dtype:
            raise DataError(
                f"synthetic cache file {path} has {key} {arrays[key].dtype}{list(arrays[key].shape)}, "
                f"expected {np.dtype(dtype)}{list(shape)}; delete it to render it again"
            )
    return SceneSample(**arrays)
