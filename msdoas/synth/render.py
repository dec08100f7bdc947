"""Rasterise pedestrians, static occluders and backgrounds with OpenCV primitives.

Every sprite is drawn into its own patch together with its silhouette mask. Composing the
sprites far-to-near into a label map gives, for each sprite, the pixels that remain visible,
which is what gt visibility is computed from (not from box overlaps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from msdoas.synth.appearance import Appearance, Colour

_SHIFT = 2  # sub-pixel precision of OpenCV drawing: coordinates in 1/4 pixel
_SCALE = 1 << _SHIFT


@dataclass
class Sprite:
    """A drawn patch placed at (left, top) in frame pixels (0-based, may be off-frame)."""

    image: np.ndarray  # (h, w, 3) uint8, BGR
    mask: np.ndarray  # (h, w) bool silhouette
    left: int
    top: int

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    def tight_box(self) -> tuple[int, int, int, int]:
        """(left, top, right, bottom) of the silhouette in frame pixels, inclusive."""
        rows = np.flatnonzero(self.mask.any(axis=1))
        cols = np.flatnonzero(self.mask.any(axis=0))
        return (self.left + int(cols[0]), self.top + int(rows[0]),
                self.left + int(cols[-1]), self.top + int(rows[-1]))


class _Canvas:
    """A patch and its mask, drawn together so the mask is exactly the painted silhouette."""

    def __init__(self, height: int, width: int) -> None:
        self.image = np.zeros((height, width, 3), np.uint8)
        self.mask = np.zeros((height, width), np.uint8)

    @staticmethod
    def _pt(x: float, y: float) -> tuple[int, int]:
        return int(round(x * _SCALE)), int(round(y * _SCALE))

    def poly(self, points: list[tuple[float, float]], colour: Colour) -> None:
        pts = np.array([self._pt(x, y) for x, y in points], np.int32)
        cv2.fillConvexPoly(self.image, pts, colour, cv2.LINE_8, _SHIFT)
        cv2.fillConvexPoly(self.mask, pts, 1, cv2.LINE_8, _SHIFT)

    def line(self, a: tuple[float, float], b: tuple[float, float], thickness: float,
             colour: Colour) -> None:
        t = max(1, int(round(thickness)))
        cv2.line(self.image, self._pt(*a), self._pt(*b), colour, t, cv2.LINE_8, _SHIFT)
        cv2.line(self.mask, self._pt(*a), self._pt(*b), 1, t, cv2.LINE_8, _SHIFT)

    def ellipse(self, centre: tuple[float, float], axes: tuple[float, float], colour: Colour,
                start: float = 0, end: float = 360) -> None:
        ax = (max(1, int(round(axes[0] * _SCALE))), max(1, int(round(axes[1] * _SCALE))))
        c = self._pt(*centre)
        cv2.ellipse(self.image, c, ax, 0, start, end, colour, -1, cv2.LINE_8, _SHIFT)
        cv2.ellipse(self.mask, c, ax, 0, start, end, 1, -1, cv2.LINE_8, _SHIFT)

    def rect(self, x0: float, y0: float, x1: float, y1: float, colour: Colour) -> None:
        self.poly([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], colour)


def _shade(colour: Colour, factor: float) -> Colour:
    return tuple(int(min(255, c * factor)) for c in colour)  # type: ignore[return-value]


def _apply_torso_pattern(canvas: _Canvas, torso: list[tuple[float, float]], app: Appearance,
                         h: float) -> None:
    if app.pattern == "solid":
        return
    torso_mask = np.zeros(canvas.mask.shape, np.uint8)
    cv2.fillConvexPoly(torso_mask, np.array([_Canvas._pt(x, y) for x, y in torso], np.int32),
                       1, cv2.LINE_8, _SHIFT)
    rows, cols = np.nonzero(torso_mask)
    if len(rows) == 0:
        return
    period = max(2, int(round(0.045 * h)))
    if app.pattern == "hstripes":
        on = (rows // period) % 2 == 0
    elif app.pattern == "vstripes":
        on = (cols // period) % 2 == 0
    elif app.pattern == "check":
        on = ((rows // period) + (cols // period)) % 2 == 0
    else:  # twotone: lower half of the torso in the second colour
        on = rows > (rows.min() + rows.max()) / 2
    canvas.image[rows[on], cols[on]] = app.pattern_colour


_DARK = 0.78  # shade of the far arm and leg in side view, so the limbs read as two


@dataclass(frozen=True)
class _Figure:
    """One pedestrian being drawn: its canvas, look and the proportions every body part is
    measured from (all lengths are fractions of the person's pixel height ``h``)."""

    canvas: _Canvas
    app: Appearance
    h: float
    cx: float  # patch column of the body's centre line
    y0: float  # patch row of the top of the head
    swing: float  # walk-cycle swing of the limbs, in [-1, 1]
    leg_t: float  # leg thickness in pixels
    arm_t: float  # arm thickness in pixels

    def Y(self, fraction: float) -> float:
        """Patch row at ``fraction`` of the body height below the top of the head."""
        return self.y0 + fraction * self.h


def _draw_leg(fig: _Figure, hip: tuple[float, float], end: tuple[float, float],
              shade: float) -> None:
    """One leg from hip to foot in trousers, shorts or bare (skirt), with its shoe."""
    app, canvas, h, leg_t = fig.app, fig.canvas, fig.h, fig.leg_t
    legwear = _shade(app.legwear_colour, shade)
    skin = _shade(app.skin, shade)
    if app.legwear == "trousers":
        canvas.line(hip, end, leg_t, legwear)
    else:
        knee = (hip[0] + 0.45 * (end[0] - hip[0]), hip[1] + 0.45 * (end[1] - hip[1]))
        canvas.line(knee, end, leg_t * 0.85, skin)
        if app.legwear == "shorts":
            canvas.line(hip, knee, leg_t * 1.1, legwear)
        else:
            canvas.line(hip, knee, leg_t * 0.85, skin)
    canvas.ellipse((end[0], end[1] + 0.005 * h), (0.045 * h, 0.02 * h),
                   _shade(app.shoes, shade))


def _draw_arm(fig: _Figure, shoulder: tuple[float, float], hand: tuple[float, float],
              shade: float) -> None:
    """One arm from shoulder to hand in long or short sleeves, with its hand."""
    app, canvas, h, arm_t = fig.app, fig.canvas, fig.h, fig.arm_t
    shirt = _shade(app.shirt, shade)
    if app.long_sleeves:
        canvas.line(shoulder, hand, arm_t, shirt)
    else:
        elbow = ((shoulder[0] + hand[0]) / 2, (shoulder[1] + hand[1]) / 2)
        canvas.line(elbow, hand, arm_t * 0.85, _shade(app.skin, shade))
        canvas.line(shoulder, elbow, arm_t * 1.1, shirt)
    canvas.ellipse(hand, (0.022 * h, 0.022 * h), _shade(app.skin, shade))


def _draw_side_view(fig: _Figure, d: float) -> None:
    """A person seen from the side, walking towards +x for d = 1 and -x for d = -1:
    the far limbs first and darker, then torso and accessories, then the near limbs
    and the head, so each part covers what it hides in reality."""
    app, canvas, h, cx, Y = fig.app, fig.canvas, fig.h, fig.cx, fig.Y
    b = app.build
    hip = (cx, Y(0.52))
    leg_len = 0.46 * h
    angle = 0.42 * fig.swing
    front_end = (hip[0] + d * leg_len * math.sin(angle), hip[1] + leg_len * math.cos(angle))
    back_end = (hip[0] - d * leg_len * math.sin(angle), hip[1] + leg_len * math.cos(angle))
    shoulder = (cx + d * 0.01 * h, Y(0.18))
    arm_len = 0.33 * h
    arm_angle = 0.5 * fig.swing
    front_hand = (shoulder[0] - d * arm_len * math.sin(arm_angle),
                  shoulder[1] + arm_len * math.cos(arm_angle))
    back_hand = (shoulder[0] + d * arm_len * math.sin(arm_angle),
                 shoulder[1] + arm_len * math.cos(arm_angle))
    _draw_arm(fig, shoulder, back_hand, _DARK)
    _draw_leg(fig, hip, back_end, _DARK)
    half_s, half_h = 0.085 * h * b, 0.075 * h * b
    if app.backpack is not None:
        canvas.rect(cx - d * (half_s + 0.075 * h), Y(0.18), cx - d * half_s * 0.8, Y(0.42),
                    app.backpack)
    _draw_skirt_and_torso(fig, half_s, half_h, 1.5)
    if app.logo is not None:
        canvas.rect(cx + d * 0.02 * h, Y(0.22), cx + d * 0.065 * h, Y(0.27), app.logo)
    _draw_leg(fig, hip, front_end, 1.0)
    _draw_arm(fig, shoulder, front_hand, 1.0)
    if app.bag is not None:
        canvas.rect(front_hand[0] - 0.04 * h, front_hand[1], front_hand[0] + 0.04 * h,
                    front_hand[1] + 0.1 * h, app.bag)
    head = (cx + d * 0.012 * h, Y(0.068))
    if app.long_hair:
        canvas.poly([(head[0] - d * 0.01 * h, Y(0.03)), (head[0] - d * 0.06 * h, Y(0.05)),
                     (head[0] - d * 0.06 * h, Y(0.2)), (head[0] - d * 0.01 * h, Y(0.2))],
                    app.hair)
    canvas.ellipse(head, (0.048 * h, 0.062 * h), app.skin)
    canvas.ellipse((head[0] - d * 0.006 * h, head[1] - 0.01 * h), (0.05 * h, 0.055 * h),
                   app.hair, 180, 360)


def _draw_skirt_and_torso(fig: _Figure, half_s: float, half_h: float, flare: float) -> None:
    """A skirt (if any) under the torso and its pattern: shoulders ``half_s`` and hips
    ``half_h`` wide on each side, the skirt widening by ``flare``."""
    app, canvas, h, cx, Y = fig.app, fig.canvas, fig.h, fig.cx, fig.Y
    if app.legwear == "skirt":
        canvas.poly([(cx - half_h, Y(0.5)), (cx + half_h, Y(0.5)),
                     (cx + half_h * flare, Y(0.72)), (cx - half_h * flare, Y(0.72))],
                    app.legwear_colour)
    torso = [(cx - half_s, Y(0.15)), (cx + half_s, Y(0.15)), (cx + half_h, Y(0.54)),
             (cx - half_h, Y(0.54))]
    canvas.poly(torso, app.shirt)
    _apply_torso_pattern(canvas, torso, app, h)


def _draw_front_view(fig: _Figure, toward: bool) -> None:
    """A person seen from the front (``toward`` the camera) or the back: legs, torso,
    arms, then the head; a backpack shows behind the torso from the front and on it from
    the back, a logo and the face only from the front."""
    app, canvas, h, cx, Y = fig.app, fig.canvas, fig.h, fig.cx, fig.Y
    b = app.build
    swing = fig.swing
    lift = 0.02 * h * swing
    hips = [(cx - 0.05 * h * b, Y(0.52)), (cx + 0.05 * h * b, Y(0.52))]
    ends = [(cx - 0.055 * h * b, Y(0.975) - max(0.0, lift)),
            (cx + 0.055 * h * b, Y(0.975) - max(0.0, -lift))]
    half_s, half_h = 0.125 * h * b, 0.1 * h * b
    for hip, end in zip(hips, ends):
        _draw_leg(fig, hip, end, 1.0)
    if app.backpack is not None and toward:
        canvas.rect(cx - half_s * 0.9, Y(0.17), cx + half_s * 0.9, Y(0.4),
                    _shade(app.backpack, _DARK))
    _draw_skirt_and_torso(fig, half_s, half_h, 1.4)
    if app.backpack is not None and not toward:
        canvas.rect(cx - half_s * 0.75, Y(0.18), cx + half_s * 0.75, Y(0.43), app.backpack)
    if app.logo is not None and toward:
        canvas.rect(cx - 0.03 * h, Y(0.22), cx + 0.03 * h, Y(0.27), app.logo)
    for side in (-1.0, 1.0):
        shoulder = (cx + side * half_s * 0.95, Y(0.17))
        hand = (cx + side * (half_s + 0.025 * h), Y(0.49) - side * 0.015 * h * swing)
        _draw_arm(fig, shoulder, hand, 1.0)
    if app.bag is not None:
        hand = (cx + half_s + 0.025 * h, Y(0.5))
        canvas.rect(hand[0] - 0.035 * h, hand[1], hand[0] + 0.045 * h, hand[1] + 0.1 * h,
                    app.bag)
    head = (cx, Y(0.068))
    if app.long_hair:
        canvas.rect(cx - 0.055 * h, Y(0.04), cx + 0.055 * h, Y(0.19), app.hair)
    if toward:
        canvas.ellipse(head, (0.05 * h, 0.062 * h), app.skin)
        canvas.ellipse((head[0], head[1] - 0.012 * h), (0.052 * h, 0.052 * h), app.hair,
                       180, 360)
    else:
        canvas.ellipse(head, (0.052 * h, 0.064 * h), app.hair)


def _draw_hat(fig: _Figure) -> None:
    """A hat (crown and a darker brim) on top of the head, drawn last over the hair."""
    app, canvas, h, cx, Y = fig.app, fig.canvas, fig.h, fig.cx, fig.Y
    canvas.rect(cx - 0.05 * h, Y(-0.005), cx + 0.05 * h, Y(0.035), app.hat)
    canvas.rect(cx - 0.065 * h, Y(0.028), cx + 0.065 * h, Y(0.04), _shade(app.hat, 0.7))


def draw_person(app: Appearance, height_px: float, facing: str, phase: float,
                stride: float, gain: float = 1.0) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Draw one pedestrian; returns (image, mask, foot_x, foot_y) in patch pixels.

    ``facing`` is one of left/right/toward/away, ``phase`` the walk-cycle angle and
    ``stride`` in [0, 1] how far the legs swing (0 when standing still).
    """
    h = float(height_px)
    width = int(math.ceil(0.7 * h)) + 6
    height = int(math.ceil(h)) + 6
    canvas = _Canvas(height, width)
    cx = width / 2.0
    y0 = 3.0
    b = app.build
    fig = _Figure(canvas=canvas, app=app, h=h, cx=cx, y0=y0, swing=math.sin(phase) * stride,
                  leg_t=0.085 * h * b, arm_t=0.055 * h * b)
    if facing in ("left", "right"):
        _draw_side_view(fig, 1.0 if facing == "right" else -1.0)
    else:
        _draw_front_view(fig, facing == "toward")
    if app.hat is not None:
        _draw_hat(fig)
    image = canvas.image
    if gain != 1.0:
        image = cv2.convertScaleAbs(image, alpha=gain)
    return image, canvas.mask.astype(bool), cx, y0 + h


OCCLUDER_KINDS = ("pole", "tree", "kiosk", "car", "sign")


@dataclass(frozen=True)
class OccluderStyle:
    kind: str
    colour: Colour
    second: Colour
    width_m: float
    height_m: float


def draw_occluder(style: OccluderStyle, px_per_m: float, gain: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Draw a static occluder standing on the ground; returns (image, mask, foot_x, foot_y)."""
    w = style.width_m * px_per_m
    h = style.height_m * px_per_m
    width, height = int(math.ceil(w)) + 6, int(math.ceil(h)) + 6
    canvas = _Canvas(height, width)
    cx, base = width / 2.0, 3.0 + h
    top = 3.0
    if style.kind == "pole":
        canvas.rect(cx - w / 2, top + 0.05 * h, cx + w / 2, base, style.colour)
        canvas.ellipse((cx, top + 0.05 * h), (w * 1.2, 0.05 * h), style.second)
    elif style.kind == "tree":
        trunk = w * 0.18
        canvas.rect(cx - trunk / 2, top + 0.45 * h, cx + trunk / 2, base, style.second)
        canvas.ellipse((cx, top + 0.3 * h), (w / 2, 0.3 * h), style.colour)
    elif style.kind == "kiosk":
        canvas.rect(cx - w / 2, top + 0.12 * h, cx + w / 2, base, style.colour)
        canvas.rect(cx - w / 2 - 2, top, cx + w / 2 + 2, top + 0.14 * h, style.second)
        canvas.rect(cx - w / 3, top + 0.3 * h, cx + w / 3, top + 0.55 * h,
                    _shade(style.colour, 0.6))
    elif style.kind == "car":
        canvas.rect(cx - w / 2, top + 0.4 * h, cx + w / 2, base - 0.15 * h, style.colour)
        canvas.poly([(cx - w / 3, top + 0.4 * h), (cx - w / 5, top), (cx + w / 5, top),
                     (cx + w / 3, top + 0.4 * h)], _shade(style.colour, 0.8))
        for side in (-1, 1):
            canvas.ellipse((cx + side * w * 0.3, base - 0.15 * h), (0.15 * h, 0.15 * h),
                           (25, 25, 25))
    else:  # sign: a board on a post
        canvas.rect(cx - w * 0.06, top + 0.4 * h, cx + w * 0.06, base, style.second)
        canvas.rect(cx - w / 2, top, cx + w / 2, top + 0.45 * h, style.colour)
    image = canvas.image
    if gain != 1.0:
        image = cv2.convertScaleAbs(image, alpha=gain)
    return image, canvas.mask.astype(bool), cx, base


def place(image: np.ndarray, mask: np.ndarray, foot_x: float, foot_y: float,
          u: float, v: float) -> Sprite:
    """Place a drawn patch so that its foot point lands on frame pixel (u, v)."""
    return Sprite(image=image, mask=mask, left=int(round(u - foot_x)),
                  top=int(round(v - foot_y)))


@dataclass
class Composition:
    frame: np.ndarray  # (H, W, 3) uint8
    labels: np.ndarray  # (H, W) int32, index of the sprite seen at each pixel or -1
    visible: np.ndarray  # (n,) visible pixels of each sprite
    area: np.ndarray  # (n,) silhouette pixels of each sprite, including those off-frame


def compose(background: np.ndarray, sprites: list[Sprite]) -> Composition:
    """Paint sprites in list order (far to near) and count what stays visible of each."""
    frame = background.copy()
    height, width = frame.shape[:2]
    labels = np.full((height, width), -1, np.int32)
    area = np.zeros(len(sprites), np.int64)
    for index, sprite in enumerate(sprites):
        area[index] = sprite.area
        sh, sw = sprite.mask.shape
        x0, y0 = max(0, sprite.left), max(0, sprite.top)
        x1, y1 = min(width, sprite.left + sw), min(height, sprite.top + sh)
        if x0 >= x1 or y0 >= y1:
            continue
        local = (slice(y0 - sprite.top, y1 - sprite.top), slice(x0 - sprite.left, x1 - sprite.left))
        mask = sprite.mask[local]
        region = (slice(y0, y1), slice(x0, x1))
        frame[region][mask] = sprite.image[local][mask]
        labels[region][mask] = index
    visible = np.bincount(labels.ravel() + 1, minlength=len(sprites) + 1)[1:]
    return Composition(frame=frame, labels=labels, visible=visible, area=area)


def visible_box(composition: Composition, index: int, sprite: Sprite
                ) -> tuple[int, int, int, int] | None:
    """(left, top, right, bottom) of the pixels of sprite ``index`` left visible, or None."""
    if composition.visible[index] == 0:
        return None
    height, width = composition.labels.shape
    sh, sw = sprite.mask.shape
    x0, y0 = max(0, sprite.left), max(0, sprite.top)
    x1, y1 = min(width, sprite.left + sw), min(height, sprite.top + sh)
    hit = composition.labels[y0:y1, x0:x1] == index
    rows = np.flatnonzero(hit.any(axis=1))
    cols = np.flatnonzero(hit.any(axis=0))
    return x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]), y0 + int(rows[-1])


def smooth_noise(rng: np.random.Generator, height: int, width: int, cells: int) -> np.ndarray:
    """Low-frequency noise in [-1, 1]: a coarse random grid, bicubically upsampled."""
    grid = rng.uniform(-1, 1, size=(cells, max(2, int(cells * width / height)))).astype(np.float32)
    return np.clip(cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC), -1, 1)


def render_background(rng: np.random.Generator, width: int, height: int, horizon: float,
                      vanish_x: float) -> tuple[np.ndarray, np.ndarray]:
    """A street scene wide enough for the camera pan, and its illumination gain map.

    Returns the BGR background with the gain applied, and the gain map (float32, H x W) that
    sprites sample at their foot point so people darken as they walk through shadows.
    """
    image = np.zeros((height, width, 3), np.uint8)
    ground = np.array(rng.integers(90, 150, size=3), np.uint8)
    image[:] = ground
    sky_rows = int(max(0, min(height, horizon)))
    if sky_rows > 0:
        # Facades along the horizon: blocks of buildings with windows.
        x = 0
        while x < width:
            bw = int(rng.integers(60, 220))
            colour = tuple(int(c) for c in rng.integers(60, 200, size=3))
            image[:sky_rows, x:x + bw] = colour
            window = tuple(int(c * 0.55) for c in colour)
            for wy in range(int(rng.integers(5, 20)), sky_rows - 10, 28):
                for wx in range(x + 8, x + bw - 14, 24):
                    cv2.rectangle(image, (wx, wy), (wx + 10, wy + 14), window, -1)
            x += bw
    # Paving: depth lines and lines converging to the vanishing point.
    line_colour = tuple(int(c * 0.8) for c in ground)
    for k in range(1, 40):
        v = horizon + (height - horizon) * (k / 40.0) ** 2 * 1.3
        if 0 <= v < height:
            cv2.line(image, (0, int(v)), (width - 1, int(v)), line_colour, 1)
    for k in range(-30, 31):
        bottom_x = vanish_x + k * 90
        cv2.line(image, (int(vanish_x), int(max(horizon, 0))), (int(bottom_x), height - 1),
                 line_colour, 1)
    texture = smooth_noise(rng, height, width, 24) * 18
    image = np.clip(image.astype(np.float32) + texture[..., None], 0, 255)
    # Illumination: a linear gradient across the scene plus soft shadow patches.
    xs = np.linspace(-0.5, 0.5, width, dtype=np.float32)[None, :]
    ys = np.linspace(-0.5, 0.5, height, dtype=np.float32)[:, None]
    gx, gy = rng.uniform(-0.35, 0.35, size=2)
    gain = 1.0 + gx * xs + gy * ys + 0.18 * smooth_noise(rng, height, width, 5)
    gain = np.clip(gain, 0.45, 1.5).astype(np.float32)
    image = np.clip(image * gain[..., None], 0, 255).astype(np.uint8)
    return image, gain
