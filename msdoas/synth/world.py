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

from msdoas.mot.formats import DISTRACTOR, PEDESTRIAN, STATIC_PERSON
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


_OCCLUDER_SIZE_M = {"pole": (0.3, 3.6), "tree": (2.4, 5.0), "kiosk": (2.0, 2.6),
                    "car": (4.2, 1.5), "sign": (1.2, 2.4)}  # (width, height) before jitter


class _Scene:
    """The world state the arrivals and the walking share, and the fixed scenery.

    Every random draw goes through the one ``rng`` in a fixed order (occluders, static
    people, initial walkers, then frame by frame), so a seed always gives the same world;
    the classes below keep that order and must not reorder their draws. The scenery
    (occluders and static people) is set up here first, before anyone walks.
    """

    def __init__(self, rng: np.random.Generator, camera: Camera,
                 settings: WorldSettings) -> None:
        self.rng, self.camera, self.settings = rng, camera, settings
        self.n_frames, self.dt = settings.frames, 1.0 / settings.fps
        self.entities: list[Entity] = []
        self.walkers: list[_Walker] = []
        self.next_id = 1
        self.zn, self.zf = camera.z_near, camera.z_far
        self.pan_max = float(camera.pan_px.max())
        # Where people may step out from behind an occluder or vanish behind it:
        # (x, z, width_m) of each occluder.
        self.portals: list[tuple[float, float, float]] = []

    def take_id(self) -> int:
        """The next free gt identity."""
        ident = self.next_id
        self.next_id += 1
        return ident

    def add_occluders(self) -> None:
        """Static occluders, spread over the whole panned range. People may step out from
        behind them or vanish behind them (into a shop, a car), as they do in real streets."""
        rng, camera = self.rng, self.camera
        for _ in range(self.settings.occluders):
            z = rng.uniform(self.zn * 1.3, self.zf * 0.75)
            lo, _ = camera.view_x(z, 0)
            hi = (camera.width - camera.cx + self.pan_max) * z / camera.focal
            kind = OCCLUDER_KINDS[int(rng.integers(len(OCCLUDER_KINDS)))]
            size = _OCCLUDER_SIZE_M[kind]
            style = OccluderStyle(kind=kind,
                                  colour=tuple(int(c) for c in rng.integers(30, 200, size=3)),
                                  second=tuple(int(c) for c in rng.integers(30, 200, size=3)),
                                  width_m=size[0] * rng.uniform(0.85, 1.15),
                                  height_m=size[1] * rng.uniform(0.85, 1.15))
            x, zz, facing, phase, stride = _empty(self.n_frames)
            x[:] = rng.uniform(lo, hi)
            zz[:] = z
            self.entities.append(Entity(0, 0, 0, None, style, x, zz, facing, phase, stride))
            self.portals.append((float(x[0]), z, style.width_m))

    def add_static(self, cls: int) -> None:
        """A standing person or mannequin facing the camera for the whole sequence."""
        rng = self.rng
        z = rng.uniform(self.zn * 1.2, self.zf * 0.8)
        lo, hi = self.camera.view_x(z, self.n_frames // 2)
        x, zz, facing, phase, stride = _empty(self.n_frames)
        x[:] = rng.uniform(lo + 0.5, hi - 0.5)
        zz[:] = z
        facing[:] = FACINGS.index("toward")
        app = mannequin_appearance(rng) if cls == DISTRACTOR else sample_appearance(rng)
        self.entities.append(Entity(self.take_id(), cls, 0, app, None, x, zz, facing, phase,
                                    stride))

    def behind_portal(self, walker: _Walker) -> bool:
        """Whether the walker is behind an occluder and inside its silhouette, seen from
        the camera (where walkers that exit behind occluders vanish)."""
        for px, pz, pw in self.portals:
            if walker.z > pz + 0.3 and abs(walker.x * pz / walker.z - px) < pw * 0.3:
                return True
        return False


class _Arrivals:
    """Who enters the world, where and when: new identities (some look-alikes), their
    arrival points and groups, and the per-frame top-up that keeps the crowd near its
    target size. Kept apart from the walking, which never creates walkers."""

    def __init__(self, scene: _Scene) -> None:
        self.scene = scene
        self.rng, self.camera, self.settings = scene.rng, scene.camera, scene.settings
        self.appearances: list[Appearance] = []

    def new_walker(self, x: float, z: float, heading: float, speed: float,
                   t: float) -> _Walker:
        """A new pedestrian identity; some copy the look of someone already seen, to make
        identities hard to tell apart."""
        rng, settings, scene = self.rng, self.settings, self.scene
        active = [w.entity.appearance for w in scene.walkers if not w.done]
        if self.appearances and rng.random() < settings.lookalike_fraction:
            pool = active if active else self.appearances
            app = make_lookalike(pool[int(rng.integers(len(pool)))], rng)
        else:
            app = sample_appearance(rng)
        self.appearances.append(app)
        arrays = _empty(scene.n_frames)
        entity = Entity(scene.take_id(), PEDESTRIAN, 1, app, None, *arrays)
        scene.entities.append(entity)
        walker = _Walker(entity=entity, x=x, z=z, heading=heading, speed=speed,
                         preferred_speed=speed, target_heading=heading,
                         next_turn=t + rng.exponential(8.0), next_stop=t + rng.exponential(9.0),
                         reenter=bool(rng.random() < settings.reentry_fraction),
                         phase=rng.uniform(0, 2 * np.pi), born=t,
                         leave_at=t + 1.5 + rng.exponential(4.0),
                         exits_behind=bool(scene.portals) and rng.random() < 0.5)
        scene.walkers.append(walker)
        return walker

    def lateral_heading(self, direction: float) -> float:
        """A heading roughly along the street (+x for direction > 0, -x otherwise)."""
        base = 0.0 if direction > 0 else math.pi
        return base + self.rng.normal(0, 0.35)

    def arrival_point(self, t_index: int, initial: bool) -> tuple[float, float, float]:
        """Where and in which direction a new walker appears: anywhere at the start, later
        from behind an occluder, from a side of the view, from far away or from nearby."""
        rng, camera, zn, zf = self.rng, self.camera, self.scene.zn, self.scene.zf
        portals = self.scene.portals
        roll = rng.random()
        if initial:
            z = rng.uniform(zn * 1.05, zf * 0.95)
            lo, hi = camera.view_x(z, t_index)
            x = rng.uniform(lo, hi)
            heading = (self.lateral_heading(rng.choice([-1.0, 1.0])) if rng.random() < 0.75
                       else rng.choice([-1.0, 1.0]) * math.pi / 2 + rng.normal(0, 0.4))
        elif roll < 0.3 and portals:
            px, pz, pw = portals[int(rng.integers(len(portals)))]
            z = pz + rng.uniform(0.4, 1.2)
            x = px * z / pz + rng.uniform(-pw / 4, pw / 4)
            heading = self.lateral_heading(rng.choice([-1.0, 1.0]))
        elif roll < 0.75:
            z = zn + (zf - zn) * rng.beta(1.2, 2.6)
            lo, hi = camera.view_x(z, t_index)
            side = rng.choice([-1.0, 1.0])
            x = hi + 0.4 if side > 0 else lo - 0.4
            heading = self.lateral_heading(-side)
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
        return x, z, heading

    def spawn(self, t_index: int, initial: bool) -> None:
        """A walker arrives, sometimes with a group of 1-3 companions walking beside it
        (crowds), who share its turn and stop times."""
        rng = self.rng
        t = t_index * self.scene.dt
        speed = float(np.clip(rng.normal(1.3, 0.25), 0.6, 2.0))
        x, z, heading = self.arrival_point(t_index, initial)
        leader = self.new_walker(x, z, heading, speed, t)
        if rng.random() < self.settings.group_fraction:
            for k in range(int(rng.integers(1, 4))):
                offset = 0.65 * (k + 1) * (1 if k % 2 == 0 else -1)
                gx = x - math.sin(heading) * offset + rng.normal(0, 0.1)
                gz = z + math.cos(heading) * offset + rng.normal(0, 0.1)
                member = self.new_walker(gx, max(gz, self.scene.zn * 0.9),
                                         heading + rng.normal(0, 0.05),
                                         speed * rng.uniform(0.97, 1.03), t)
                member.next_turn, member.next_stop = leader.next_turn, leader.next_stop

    def maybe_spawn(self, t_index: int) -> None:
        """Keep the crowd near its target size: the fewer live walkers, the likelier one
        arrives in this frame."""
        people = self.settings.people
        live = sum(1 for w in self.scene.walkers if not w.done)
        if live < people and self.rng.random() < 0.12 * (people - live + 1) / 3:
            self.spawn(t_index, initial=False)


class _Walking:
    """How a walker already in the world moves from frame to frame: its decisions (leave,
    turn, stop and go), the bounded turn and step, and leaving, hiding and coming back.
    It only updates walkers and records their paths; arrivals live in ``_Arrivals``."""

    def __init__(self, scene: _Scene) -> None:
        self.scene = scene
        self.rng, self.camera, self.dt = scene.rng, scene.camera, scene.dt
        self.zn, self.zf = scene.zn, scene.zf
        self.max_turn = 1.3 * self.dt

    def plan_moves(self, walker: _Walker, t_index: int, t: float) -> None:
        """Time-driven decisions: leave the view when the stay is over, turn now and then,
        stop and go; then ease the speed towards the wanted one."""
        rng, dt = self.rng, self.dt
        if t >= walker.leave_at:  # done here: head for the nearer side of the view
            lo, hi = self.camera.view_x(walker.z, t_index)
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

    def move(self, walker: _Walker) -> None:
        """Turn (at a bounded rate) towards the target heading, step forward, advance the
        walk cycle and update which way the walker is seen facing."""
        dt, zn, zf = self.dt, self.zn, self.zf
        # Keep depth inside the walkable band unless the walker is leaving.
        vz = math.sin(walker.target_heading)
        if (walker.z > zf and vz > 0) or (walker.z < zn * 1.05 and vz < 0 and
                                          self.rng.random() < 0.02):
            walker.target_heading = -walker.target_heading
        delta = (walker.target_heading - walker.heading + math.pi) % (2 * math.pi) - math.pi
        walker.heading += float(np.clip(delta, -self.max_turn, self.max_turn))
        vx, vz = math.cos(walker.heading), math.sin(walker.heading)
        walker.x += walker.speed * vx * dt
        walker.z += walker.speed * vz * dt
        walker.phase += 2 * math.pi * walker.speed * dt / 1.5
        if walker.speed > 0.2:
            if abs(vx) >= 0.55:
                walker.facing = 1 if vx > 0 else 0
            else:
                walker.facing = 2 if vz < 0 else 3

    def step(self, walker: _Walker, t_index: int, t: float) -> None:
        """Advance one walker by one frame and record where it is, unless it is hidden,
        has vanished behind an occluder or has left the view."""
        if walker.hidden_left >= 0:  # off view, about to come back
            walker.hidden_left -= self.dt
            if walker.hidden_left < 0:
                walker.heading = walker.target_heading = walker.heading + math.pi
                walker.reenter = False
            return
        self.plan_moves(walker, t_index, t)
        self.move(walker)
        lo, hi = self.camera.view_x(walker.z, t_index)
        outside = (walker.x < lo - 1.2 or walker.x > hi + 1.2 or walker.z < self.zn * 0.75
                   or walker.z > self.zf * 1.25)
        if walker.exits_behind and t - walker.born > 1.5 and self.scene.behind_portal(walker):
            walker.done = True
            return
        if outside:
            if walker.reenter:  # wait off view, then come back with the same identity
                walker.hidden_left = self.rng.uniform(0.8, 3.0)
                walker.x = float(np.clip(walker.x, lo - 1.0, hi + 1.0))
                walker.z = float(np.clip(walker.z, self.zn * 0.9, self.zf * 1.1))
                return
            walker.done = True
            return
        entity = walker.entity
        entity.x[t_index], entity.z[t_index] = walker.x, walker.z
        entity.facing[t_index] = walker.facing
        entity.phase[t_index] = walker.phase
        entity.stride[t_index] = min(1.0, walker.speed / 1.2)


def simulate(rng: np.random.Generator, camera: Camera, settings: WorldSettings) -> list[Entity]:
    """Run the crowd for ``settings.frames`` frames; returns all entities with their paths."""
    scene = _Scene(rng, camera, settings)
    scene.add_occluders()
    for _ in range(settings.static_people):
        scene.add_static(STATIC_PERSON)
    for _ in range(settings.mannequins):
        scene.add_static(DISTRACTOR)
    arrivals = _Arrivals(scene)
    for _ in range(settings.people):
        arrivals.spawn(0, initial=True)
    walking = _Walking(scene)
    for t_index in range(scene.n_frames):
        t = t_index * scene.dt
        arrivals.maybe_spawn(t_index)
        for walker in scene.walkers:
            if not walker.done:
                walking.step(walker, t_index, t)
    return scene.entities


def count_identities(entities: list[Entity]) -> int:
    return sum(1 for e in entities if e.ident > 0 and np.isfinite(e.x).any())
