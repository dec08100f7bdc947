"""The synthetic world: a ground plane seen by a pinhole camera, and people walking on it.

People move in metres on the ground (X lateral, Z depth from the camera); the camera
projects them with perspective, so scale follows depth. Behaviour that makes tracking
hard in MOT17 is simulated on purpose: groups walking together (crowds), people crossing,
turning and stop-and-go paths, leaving the view and coming back with the same identity,
standing people and mannequins (distractor classes), static occluders and camera pans.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from msdoas.mot import DISTRACTOR, PEDESTRIAN, STATIC_PERSON
from msdoas.synth.appearance import (Appearance, make_lookalike, mannequin_appearance,
                                     sample_appearance)
from msdoas.synth.render import OCCLUDER_KINDS, OccluderStyle

FACINGS = ("left", "right", "toward", "away")


@dataclass(frozen=True)
class Camera:
    """Pinhole camera over a flat ground; ``pan_px[t]`` shifts the view for moving cameras."""

    width: int
    height: int
    focal: float
    horizon: float
    height_m: float
    pan_px: np.ndarray
    z_near: float
    z_far: float

    @property
    def cx(self) -> float:
        return self.width / 2.0

    def project(self, x: np.ndarray, z: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
        """Foot pixel (u, v) and pixels per metre at ground point (x, z) in frame t."""
        scale = self.focal / z
        return self.cx + x * scale - self.pan_px[t], self.horizon + self.height_m * scale, scale

    def view_x(self, z: float, t: int) -> tuple[float, float]:
        """Lateral extent (metres) of the view at depth z in frame t."""
        pan = float(self.pan_px[t])
        return (pan - self.cx) * z / self.focal, (self.width - self.cx + pan) * z / self.focal

    def person_height_at_row(self, v: np.ndarray, height_m: float = 1.75) -> np.ndarray:
        """Pixel height of a person whose feet are on image row v (for false alarms)."""
        return np.maximum(v - self.horizon, 1.0) * height_m / self.height_m


def make_camera(rng: np.random.Generator, width: int, height: int, frames: int,
                moving: bool) -> Camera:
    fov = math.radians(rng.uniform(55, 75))
    focal = width / (2 * math.tan(fov / 2))
    near_height = rng.uniform(0.5, 0.62) * height  # pixel height of the nearest people
    far_height = rng.uniform(0.08, 0.11) * height
    k = rng.uniform(1.25, 1.9)  # camera height in person heights
    horizon = height * 1.02 - k * near_height
    height_m = 1.75 * k
    t = np.arange(frames, dtype=np.float64)
    if moving:
        span = rng.uniform(0.5, 0.8) * width
        pan = span * (0.5 - 0.5 * np.cos(np.pi * t / max(1, frames - 1)))
        pan += rng.uniform(4, 10) * np.sin(2 * np.pi * t / rng.uniform(20, 40))  # hand jitter
        pan -= pan.min()
    else:
        pan = np.zeros(frames)
    return Camera(width=width, height=height, focal=focal, horizon=horizon, height_m=height_m,
                  pan_px=pan, z_near=focal * 1.75 / near_height,
                  z_far=focal * 1.75 / far_height)


@dataclass
class Entity:
    """A person, standing person, mannequin or occluder, with its per-frame ground path."""

    ident: int  # gt identity; 0 for occluders
    cls: int  # MOT17 class; 0 for occluders
    consider: int
    appearance: Appearance | None
    occluder: OccluderStyle | None
    x: np.ndarray  # metres, NaN where the entity is not in the world
    z: np.ndarray
    facing: np.ndarray  # index into FACINGS
    phase: np.ndarray
    stride: np.ndarray


@dataclass
class _Walker:
    entity: Entity
    x: float
    z: float
    heading: float
    speed: float
    preferred_speed: float
    target_heading: float
    next_turn: float
    next_stop: float
    stop_left: float = 0.0
    reenter: bool = False
    hidden_left: float = -1.0
    born: float = 0.0
    leave_at: float = math.inf
    exits_behind: bool = False
    phase: float = 0.0
    facing: int = 1
    done: bool = False


@dataclass(frozen=True)
class WorldSettings:
    frames: int
    fps: float
    people: int  # target number of pedestrians in the world at once
    lookalike_fraction: float
    reentry_fraction: float
    group_fraction: float
    static_people: int
    mannequins: int
    occluders: int


def _empty(frames: int) -> tuple[np.ndarray, ...]:
    nan = np.full(frames, np.nan)
    return nan.copy(), nan.copy(), np.zeros(frames, np.int8), np.zeros(frames), np.zeros(frames)


def simulate(rng: np.random.Generator, camera: Camera, settings: WorldSettings) -> list[Entity]:
    """Run the crowd for ``settings.frames`` frames; returns all entities with their paths."""
    n_frames, dt = settings.frames, 1.0 / settings.fps
    entities: list[Entity] = []
    walkers: list[_Walker] = []
    appearances: list[Appearance] = []
    next_id = 1
    zn, zf = camera.z_near, camera.z_far
    pan_max = float(camera.pan_px.max())

    # Static occluders, spread over the whole panned range. People may step out from behind
    # them or vanish behind them (into a shop, a car), as they do in real streets.
    portals: list[tuple[float, float, float]] = []
    for _ in range(settings.occluders):
        z = rng.uniform(zn * 1.3, zf * 0.75)
        lo, _ = camera.view_x(z, 0)
        hi = (camera.width - camera.cx + pan_max) * z / camera.focal
        kind = OCCLUDER_KINDS[int(rng.integers(len(OCCLUDER_KINDS)))]
        size = {"pole": (0.3, 3.6), "tree": (2.4, 5.0), "kiosk": (2.0, 2.6), "car": (4.2, 1.5),
                "sign": (1.2, 2.4)}[kind]
        style = OccluderStyle(kind=kind,
                              colour=tuple(int(c) for c in rng.integers(30, 200, size=3)),
                              second=tuple(int(c) for c in rng.integers(30, 200, size=3)),
                              width_m=size[0] * rng.uniform(0.85, 1.15),
                              height_m=size[1] * rng.uniform(0.85, 1.15))
        x, zz, facing, phase, stride = _empty(n_frames)
        x[:] = rng.uniform(lo, hi)
        zz[:] = z
        entities.append(Entity(0, 0, 0, None, style, x, zz, facing, phase, stride))
        portals.append((float(x[0]), z, style.width_m))

    def add_static(cls: int) -> None:
        nonlocal next_id
        z = rng.uniform(zn * 1.2, zf * 0.8)
        lo, hi = camera.view_x(z, n_frames // 2)
        x, zz, facing, phase, stride = _empty(n_frames)
        x[:] = rng.uniform(lo + 0.5, hi - 0.5)
        zz[:] = z
        facing[:] = FACINGS.index("toward")
        app = mannequin_appearance(rng) if cls == DISTRACTOR else sample_appearance(rng)
        entities.append(Entity(next_id, cls, 0, app, None, x, zz, facing, phase, stride))
        next_id += 1

    for _ in range(settings.static_people):
        add_static(STATIC_PERSON)
    for _ in range(settings.mannequins):
        add_static(DISTRACTOR)

    def new_walker(x: float, z: float, heading: float, speed: float, t: float) -> _Walker:
        nonlocal next_id
        active = [w.entity.appearance for w in walkers if not w.done]
        if appearances and rng.random() < settings.lookalike_fraction:
            pool = active if active else appearances
            app = make_lookalike(pool[int(rng.integers(len(pool)))], rng)
        else:
            app = sample_appearance(rng)
        appearances.append(app)
        arrays = _empty(n_frames)
        entity = Entity(next_id, PEDESTRIAN, 1, app, None, *arrays)
        next_id += 1
        entities.append(entity)
        walker = _Walker(entity=entity, x=x, z=z, heading=heading, speed=speed,
                         preferred_speed=speed, target_heading=heading,
                         next_turn=t + rng.exponential(8.0), next_stop=t + rng.exponential(9.0),
                         reenter=bool(rng.random() < settings.reentry_fraction),
                         phase=rng.uniform(0, 2 * np.pi), born=t,
                         leave_at=t + 1.5 + rng.exponential(4.0),
                         exits_behind=bool(portals) and rng.random() < 0.5)
        walkers.append(walker)
        return walker

    def lateral_heading(direction: float) -> float:
        base = 0.0 if direction > 0 else math.pi
        return base + rng.normal(0, 0.35)

    def spawn(t_index: int, initial: bool) -> None:
        t = t_index * dt
        speed = float(np.clip(rng.normal(1.3, 0.25), 0.6, 2.0))
        roll = rng.random()
        if initial:
            z = rng.uniform(zn * 1.05, zf * 0.95)
            lo, hi = camera.view_x(z, t_index)
            x = rng.uniform(lo, hi)
            heading = (lateral_heading(rng.choice([-1.0, 1.0])) if rng.random() < 0.75
                       else rng.choice([-1.0, 1.0]) * math.pi / 2 + rng.normal(0, 0.4))
        elif roll < 0.3 and portals:
            px, pz, pw = portals[int(rng.integers(len(portals)))]
            z = pz + rng.uniform(0.4, 1.2)
            x = px * z / pz + rng.uniform(-pw / 4, pw / 4)
            heading = lateral_heading(rng.choice([-1.0, 1.0]))
        elif roll < 0.75:
            z = zn + (zf - zn) * rng.beta(1.2, 2.6)
            lo, hi = camera.view_x(z, t_index)
            side = rng.choice([-1.0, 1.0])
            x = hi + 0.4 if side > 0 else lo - 0.4
            heading = lateral_heading(-side)
        elif roll < 0.88:
            z = zf * 0.97
            lo, hi = camera.view_x(z, t_index)
            x = rng.uniform(lo, hi)
            heading = -math.pi / 2 + rng.normal(0, 0.35)
        else:
            z = zn * 0.9
            lo, hi = camera.view_x(z, t_index)
            x = rng.uniform(lo, hi)
            heading = math.pi / 2 + rng.normal(0, 0.35)
        leader = new_walker(x, z, heading, speed, t)
        if rng.random() < settings.group_fraction:
            for k in range(int(rng.integers(1, 4))):
                offset = 0.65 * (k + 1) * (1 if k % 2 == 0 else -1)
                gx = x - math.sin(heading) * offset + rng.normal(0, 0.1)
                gz = z + math.cos(heading) * offset + rng.normal(0, 0.1)
                member = new_walker(gx, max(gz, zn * 0.9), heading + rng.normal(0, 0.05),
                                    speed * rng.uniform(0.97, 1.03), t)
                member.next_turn, member.next_stop = leader.next_turn, leader.next_stop

    for _ in range(settings.people):
        spawn(0, initial=True)

    max_turn = 1.3 * dt
    for t_index in range(n_frames):
        t = t_index * dt
        live = sum(1 for w in walkers if not w.done)
        if live < settings.people and rng.random() < 0.12 * (settings.people - live + 1) / 3:
            spawn(t_index, initial=False)
        for walker in walkers:
            if walker.done:
                continue
            entity = walker.entity
            if walker.hidden_left >= 0:  # off view, about to come back
                walker.hidden_left -= dt
                if walker.hidden_left < 0:
                    walker.heading = walker.target_heading = walker.heading + math.pi
                    walker.reenter = False
                continue
            if t >= walker.leave_at:  # done here: head for the nearer side of the view
                lo, hi = camera.view_x(walker.z, t_index)
                walker.target_heading = 0.0 if hi - walker.x < walker.x - lo else math.pi
                walker.next_turn = walker.next_stop = math.inf
                walker.leave_at = math.inf
            if t >= walker.next_turn:
                walker.target_heading = walker.heading + rng.uniform(-1.6, 1.6)
                walker.next_turn = t + rng.exponential(8.0)
            if t >= walker.next_stop:
                walker.stop_left = rng.uniform(0.8, 3.0)
                walker.next_stop = t + walker.stop_left + rng.exponential(9.0)
            target_speed = 0.0 if walker.stop_left > 0 else walker.preferred_speed
            walker.stop_left = max(0.0, walker.stop_left - dt)
            walker.speed += float(np.clip(target_speed - walker.speed, -2.0 * dt, 1.5 * dt))
            # Keep depth inside the walkable band unless the walker is leaving.
            vz = math.sin(walker.target_heading)
            if (walker.z > zf and vz > 0) or (walker.z < zn * 1.05 and vz < 0 and
                                              rng.random() < 0.02):
                walker.target_heading = -walker.target_heading
            delta = (walker.target_heading - walker.heading + math.pi) % (2 * math.pi) - math.pi
            walker.heading += float(np.clip(delta, -max_turn, max_turn))
            vx, vz = math.cos(walker.heading), math.sin(walker.heading)
            walker.x += walker.speed * vx * dt
            walker.z += walker.speed * vz * dt
            walker.phase += 2 * math.pi * walker.speed * dt / 1.5
            if walker.speed > 0.2:
                if abs(vx) >= 0.55:
                    walker.facing = 1 if vx > 0 else 0
                else:
                    walker.facing = 2 if vz < 0 else 3
            lo, hi = camera.view_x(walker.z, t_index)
            outside = (walker.x < lo - 1.2 or walker.x > hi + 1.2 or walker.z < zn * 0.75
                       or walker.z > zf * 1.25)
            if walker.exits_behind and t - walker.born > 1.5:
                for px, pz, pw in portals:
                    # Behind the occluder and inside its silhouette, seen from the camera.
                    if walker.z > pz + 0.3 and abs(walker.x * pz / walker.z - px) < pw * 0.3:
                        walker.done = True
                        break
                if walker.done:
                    continue
            if outside:
                if walker.reenter:
                    walker.hidden_left = rng.uniform(0.8, 3.0)
                    walker.x = float(np.clip(walker.x, lo - 1.0, hi + 1.0))
                    walker.z = float(np.clip(walker.z, zn * 0.9, zf * 1.1))
                    continue
                walker.done = True
                continue
            entity.x[t_index], entity.z[t_index] = walker.x, walker.z
            entity.facing[t_index] = walker.facing
            entity.phase[t_index] = walker.phase
            entity.stride[t_index] = min(1.0, walker.speed / 1.2)
    return entities


def count_identities(entities: list[Entity]) -> int:
    return sum(1 for e in entities if e.ident > 0 and np.isfinite(e.x).any())
