"""The tracker's variants and what each one's appearance strategy needs.

The one declaration that the tracking stage, the rules, ``tune`` and the config schema read
(never variant names): whether a variant needs the detections' features, an MS-DoAS head
file, and which of the appearance settings it reads. Plain data without imports, so the
config's schema can read it without pulling the tracker into every stage's code version.
The strategies themselves are in :mod:`msdoas.tracking.appearance`.
"""

from __future__ import annotations

from dataclasses import dataclass

MOTION, SINGLE_SHOT, MULTI_SHOT = "motion", "ssdoas", "msdoas"
#: tracker settings that only strategies with appearance read
APPEARANCE_KEYS = ("appearance_weight", "reid", "reid_similarity", "reid_radius",
                   "appearance_scale")


@dataclass(frozen=True)
class Needs:
    """What a variant's strategy needs: features, a head, the appearance settings."""

    features: bool
    head: bool

    @property
    def appearance_keys(self) -> tuple[str, ...]:
        return APPEARANCE_KEYS if self.features else ()


#: every variant, the default first
NEEDS = {MULTI_SHOT: Needs(features=True, head=True),
         SINGLE_SHOT: Needs(features=True, head=False),
         MOTION: Needs(features=False, head=False)}
VARIANTS = tuple(NEEDS)


#: ``<strategy>@<variant>``: a variant's strategy run with another variant's settings (its
#: tracker.variant_settings and tune winners), e.g. ``ssdoas@msdoas``
SETTINGS_OF = "@"


def strategy_of(variant: str) -> str:
    """The appearance strategy of a (possibly ``strategy@settings``) variant name."""
    return variant.partition(SETTINGS_OF)[0]


def settings_variant_of(variant: str) -> str:
    """The variant whose settings ``variant`` tracks with (its own, or the one after @)."""
    strategy, _, donor = variant.partition(SETTINGS_OF)
    return donor or strategy


def settings_swaps(variants: list[str]) -> list[str]:
    """The comparison variants ``all`` also tracks: ssdoas with msdoas's settings, where
    both run, so that a table tells how much of their gap is appearance and how much is
    settings."""
    return ([f"{SINGLE_SHOT}{SETTINGS_OF}{MULTI_SHOT}"]
            if SINGLE_SHOT in variants and MULTI_SHOT in variants else [])


def needs_of(variant: str) -> Needs:
    """What ``variant`` (or ``strategy@settings``) needs; a name that is no variant is an
    error naming them."""
    for name in (strategy_of(variant), settings_variant_of(variant)):
        if name not in NEEDS:
            raise ValueError(f"tracker variant must be one of {VARIANTS}, not {variant!r}")
    return NEEDS[strategy_of(variant)]


def reads_setting(variant: str, key: str) -> bool:
    """Whether ``variant`` reads the tracker setting ``key`` (motion: no appearance key)."""
    return key not in APPEARANCE_KEYS or key in needs_of(variant).appearance_keys
