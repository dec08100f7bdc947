"""Identity appearance: what makes one synthetic pedestrian look like themself and not another.

Colours are BGR (OpenCV order). Look-alikes copy an identity and change one small detail, so
that appearance alone is ambiguous for a controlled share of pairs, as in real crowds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

Colour = tuple[int, int, int]

# Clothing palette (BGR): dark, neutral and a few saturated colours, as seen on streets.
_CLOTHES = np.array([
    (30, 30, 30), (60, 60, 60), (110, 110, 110), (200, 200, 200), (235, 235, 235),
    (120, 60, 20), (90, 40, 10), (160, 110, 40), (40, 40, 140), (30, 30, 190),
    (40, 120, 40), (50, 90, 70), (80, 150, 200), (140, 180, 210), (30, 110, 200),
    (120, 40, 120), (170, 120, 150), (20, 70, 110), (100, 140, 150), (60, 160, 160),
], dtype=np.int32)
_SKIN = np.array([(180, 200, 240), (150, 180, 225), (110, 150, 200), (80, 110, 160),
                  (60, 80, 120), (45, 60, 95)], dtype=np.int32)
_HAIR = np.array([(20, 20, 20), (30, 40, 60), (40, 70, 110), (80, 140, 190), (150, 150, 150),
                  (30, 30, 90)], dtype=np.int32)

PATTERNS = ("solid", "hstripes", "vstripes", "check", "twotone")
LEGWEAR = ("trousers", "shorts", "skirt")


@dataclass(frozen=True)
class Appearance:
    """Everything the renderer needs to draw one identity, in any pose and at any scale."""

    skin: Colour
    hair: Colour
    long_hair: bool
    shirt: Colour
    pattern: str
    pattern_colour: Colour
    long_sleeves: bool
    legwear: str
    legwear_colour: Colour
    shoes: Colour
    height_m: float
    build: float
    hat: Colour | None
    backpack: Colour | None
    bag: Colour | None
    logo: Colour | None


def _pick(rng: np.random.Generator, palette: np.ndarray, jitter: int = 18) -> Colour:
    base = palette[rng.integers(len(palette))]
    colour = np.clip(base + rng.integers(-jitter, jitter + 1, size=3), 0, 255)
    return (int(colour[0]), int(colour[1]), int(colour[2]))


def _maybe(rng: np.random.Generator, p: float, palette: np.ndarray = _CLOTHES) -> Colour | None:
    return _pick(rng, palette) if rng.random() < p else None


def sample_appearance(rng: np.random.Generator) -> Appearance:
    shirt = _pick(rng, _CLOTHES)
    legwear = LEGWEAR[int(rng.choice(3, p=[0.75, 0.12, 0.13]))]
    return Appearance(
        skin=_pick(rng, _SKIN, 10),
        hair=_pick(rng, _HAIR, 10),
        long_hair=bool(rng.random() < 0.35),
        shirt=shirt,
        pattern=PATTERNS[int(rng.choice(5, p=[0.45, 0.17, 0.13, 0.12, 0.13]))],
        pattern_colour=_pick(rng, _CLOTHES),
        long_sleeves=bool(rng.random() < 0.6),
        legwear=legwear,
        legwear_colour=_pick(rng, _CLOTHES),
        shoes=_pick(rng, _CLOTHES[:8]),
        height_m=float(np.clip(rng.normal(1.74, 0.09), 1.5, 1.98)),
        build=float(rng.uniform(0.85, 1.2)),
        hat=_maybe(rng, 0.15),
        backpack=_maybe(rng, 0.3),
        bag=_maybe(rng, 0.15),
        logo=_maybe(rng, 0.2),
    )


def make_lookalike(original: Appearance, rng: np.random.Generator) -> Appearance:
    """The same clothes, build and height with exactly one small detail changed."""
    detail = int(rng.integers(5))
    if detail == 0:
        change = {"shoes": _pick(rng, _CLOTHES)}
    elif detail == 1:
        change = {"logo": None if original.logo is not None else _pick(rng, _CLOTHES)}
    elif detail == 2:
        change = {"hat": None if original.hat is not None else _pick(rng, _CLOTHES)}
    elif detail == 3:
        change = {"bag": None if original.bag is not None else _pick(rng, _CLOTHES)}
    else:
        change = {"hair": _pick(rng, _HAIR, 10), "long_hair": not original.long_hair}
    return dataclasses.replace(original, **change)


def mannequin_appearance(rng: np.random.Generator) -> Appearance:
    """A shop-window figure: person-shaped, uniform grey-white (a class 8 distractor)."""
    tone = int(rng.integers(170, 230))
    grey = (tone, tone, tone - 5)
    return Appearance(skin=grey, hair=grey, long_hair=False, shirt=grey, pattern="solid",
                      pattern_colour=grey, long_sleeves=True, legwear="trousers",
                      legwear_colour=grey, shoes=grey, height_m=1.8, build=0.9, hat=None,
                      backpack=None, bag=None, logo=None)
