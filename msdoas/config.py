"""Load and validate config.yaml against workflow/schemas/config.schema.yaml.

Errors name the key path and what is allowed, so a typo or an out-of-range value stops the
run before any job starts.
"""

from __future__ import annotations

import dataclasses
import logging
import re
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from msdoas.errors import ConfigError

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SCHEMA_PATH = PROJECT_ROOT / "workflow" / "schemas" / "config.schema.yaml"
DEFAULT_CONFIG = PROJECT_ROOT / "config.yaml"


#: tracker keys a track job does not read (which sequences, which variants, which head
#: file are the rule's inputs; the thresholds are resolved per detector; the variants' own
#: values are merged in): the others are the association keys a variant may set
TRACKER_WORKFLOW_KEYS = ("head", "variants", "splits", "real_sequences", "detector_scores",
                         "use_tuned",
                         "overlay_frames", "variant_settings")


def load_schema() -> dict[str, Any]:
    """The config schema, with the tracker's variants (their declaration) and, for
    ``tracker.variant_settings`` and ``tuning.grid``, the tracker's own association keys
    filled in (one definition of each variant, key and type)."""
    from msdoas.tracking.variants import VARIANTS
    with open(SCHEMA_PATH, encoding="utf-8") as handle:
        schema = yaml.safe_load(handle)
    tracker = schema["properties"]["tracker"]["properties"]
    association = {k: v for k, v in tracker.items()
                   if k not in TRACKER_WORKFLOW_KEYS and k != "bf16"}
    tracker["variants"]["items"]["enum"] = list(VARIANTS)
    schema["properties"]["interpolation"]["properties"]["variants"]["items"]["enum"] = list(
        VARIANTS)
    schema["properties"]["tuning"]["properties"]["transfer_variants"]["items"]["enum"] = list(
        VARIANTS)
    tracker["variant_settings"]["properties"] = {
        variant: {"description": f"The {variant} variant's own values.", "type": "object",
                  "additionalProperties": False, "properties": association}
        for variant in VARIANTS}
    schema["properties"]["tuning"]["properties"]["grid"].update(
        additionalProperties=False,
        properties={k: {"description": f"Values of tracker.{k} to try.", "type": "array",
                        "minItems": 1, "items": v} for k, v in association.items()})
    return schema


def _key_path(parts: list[Any]) -> str:
    path = ""
    for part in parts:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path or "(top level)"


def _allowed(schema: dict[str, Any]) -> str:
    bits = []
    if "enum" in schema:
        bits.append("one of " + ", ".join(map(repr, schema["enum"])))
    if "type" in schema:
        bits.append(f"type {schema['type']}")
    if "minimum" in schema or "maximum" in schema:
        bits.append(f"range [{schema.get('minimum', '-inf')}, {schema.get('maximum', 'inf')}]")
    if "properties" in schema:
        bits.append("keys " + ", ".join(schema["properties"]))
    if "minItems" in schema:
        bits.append(f"{schema['minItems']}..{schema.get('maxItems', 'n')} items")
    return "; ".join(bits) if bits else "see workflow/schemas/config.schema.yaml"


def _semantic_checks(config: dict[str, Any]) -> list[str]:
    problems = []
    synth = config["synth"]
    for key in ("frames", "people"):
        low, high = synth[key]
        if low > high:
            problems.append(f"config key 'synth.{key}': [{low}, {high}] has min > max. "
                            "Allowed: [min, max] with min <= max")
    m_pos, m_neg = config["embedding"]["margins"]
    if not m_pos < m_neg:
        problems.append(f"config key 'embedding.margins': [{m_pos}, {m_neg}] needs the positive "
                        "margin below the negative one. Allowed: 0 <= m+ < m- <= 1")
    tracklets = config["tracklets"]
    if not 2 * tracklets["N"] < tracklets["T"]:
        problems.append(f"config key 'tracklets.N': {tracklets['N']} intruders with "
                        f"T={tracklets['T']} could outvote the agent. Allowed: N < T/2")
    if tracklets["S"] > tracklets["T"] - 1:
        problems.append(f"config key 'tracklets.S': {tracklets['S']} steps do not fit in "
                        f"T={tracklets['T']}. Allowed: 1 <= S <= T-1")
    if tracklets["F"] < 2:
        problems.append("config key 'tracklets.F': a frame step needs F >= 2. Allowed: F >= 2")
    for name, (low, high) in config["tracker"]["detector_scores"].items():
        if low > high:
            problems.append(f"config key 'tracker.detector_scores.{name}': [{low}, {high}] "
                            "has low > high. Allowed: [low, high] with low <= high")
    return problems


_TRUE, _FALSE = ("true", "yes", "on"), ("false", "no", "off")


def _parsed_scalar(text: str, schema: dict[str, Any]) -> Any:
    """``text`` as the schema's non-string type, or ``text`` itself if it is none of them."""
    types = schema.get("type", [])
    types = [types] if isinstance(types, str) else list(types)
    allowed = schema.get("enum")
    if "string" in types or (allowed is not None and text in allowed):
        return text
    lowered = text.strip().lower()
    candidates = []
    if lowered in _TRUE + _FALSE:
        candidates.append(lowered in _TRUE)
    if re.fullmatch(r"[+-]?\d+", text.strip()):
        candidates.append(int(text))
    try:
        candidates.append(float(text))
    except ValueError:
        pass
    for value in candidates:
        if allowed is not None and value in allowed and not isinstance(value, float):
            return value
        if isinstance(value, bool) and "boolean" in types:
            return value
        if (isinstance(value, int) and not isinstance(value, bool)
                and ("integer" in types or "number" in types)):
            return value
        if isinstance(value, float) and "number" in types:
            return value
    return text


def coerce_strings(value: Any, schema: dict[str, Any]) -> Any:
    """Strings where the schema wants a number or a boolean, parsed (``--config`` hands nested
    values to the workflow as strings: ``tracker='{appearance_weight: 0.5}'`` gives '0.5').
    Strings the schema allows (``auto`` of ``auto|true|false``, paths) stay strings."""
    if isinstance(value, str):
        return _parsed_scalar(value, schema)
    if isinstance(value, dict):
        properties = schema.get("properties", {})
        patterns = schema.get("patternProperties", {})
        for key in list(value):
            sub = properties.get(key) or next(
                (s for p, s in patterns.items() if re.search(p, str(key))), None)
            if sub is not None:
                value[key] = coerce_strings(value[key], sub)
        return value
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        return [coerce_strings(item, schema["items"]) for item in value]
    return value


def _read_yaml(path: Path) -> Any:
    with open(path, encoding="utf-8") as handle:
        return yaml.safe_load(handle)


def share_changed_tracker_values(config: dict[str, Any], base: dict[str, Any]
                                 ) -> list[str]:
    """Make a shared ``tracker`` value that differs from ``base``'s (a ``--config`` or
    ``--configfile`` over config.yaml) act on every variant, in place: it replaces a
    variant's ``variant_settings`` value that is still ``base``'s, so no given value is
    silently shadowed; a variant's own value changed too wins for that variant. Returns
    one line per value applied, to tell the user."""
    tracker, base_tracker = config.get("tracker"), (base or {}).get("tracker") or {}
    if not isinstance(tracker, dict) or not isinstance(tracker.get("variant_settings"), dict):
        return []
    base_own = base_tracker.get("variant_settings") or {}
    applied = []
    for key, value in tracker.items():
        if key in TRACKER_WORKFLOW_KEYS or key not in base_tracker or value == base_tracker[key]:
            continue
        for variant, own in tracker["variant_settings"].items():
            if not isinstance(own, dict) or key not in own:
                continue
            shadowing = own[key]
            if shadowing == (base_own.get(variant) or {}).get(key):
                own[key] = value
                applied.append(f"tracker.{key}: {value!r} (given) applies to {variant} too, "
                               f"over its variant_settings value {shadowing!r}")
    return applied


def validate_config(config: dict[str, Any], base: str | Path | None = None
                    ) -> dict[str, Any]:
    """Raise :class:`ConfigError` listing every problem; return the config (its strings that
    stand for numbers or booleans parsed, in place: :func:`coerce_strings`) if none.
    ``base``: the config file the given values were merged over (the Snakefile's
    config.yaml), whose changed shared tracker values then act on every variant
    (:func:`share_changed_tracker_values`, each one logged)."""
    schema = load_schema()
    coerce_strings(config, schema)
    if base is not None:
        base_config = coerce_strings(_read_yaml(Path(base)), schema)
        for line in share_changed_tracker_values(config, base_config):
            log.warning("%s", line)
    validator = jsonschema.Draft202012Validator(schema)
    problems = []
    for error in sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path)):
        path = list(error.absolute_path)
        if error.validator == "additionalProperties":
            known = ", ".join([*error.schema.get("properties", {}),
                               *(f"names matching {p}" for p in
                                 error.schema.get("patternProperties", {}))])
            patterns = [re.compile(p) for p in error.schema.get("patternProperties", {})]
            extra = sorted(k for k in set(error.instance) - set(error.schema.get("properties", {}))
                           if not any(p.search(k) for p in patterns))
            for key in extra:
                problems.append(f"config key '{_key_path(path + [key])}' is unknown. "
                                f"Allowed keys here: {known}")
            continue
        problems.append(f"config key '{_key_path(path)}': {error.message}. "
                        f"Allowed: {_allowed(error.schema)}")
    if not problems:
        problems = _semantic_checks(config)
    if problems:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(problems))
    return config


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        config = _read_yaml(path)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(config, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level")
    # a file other than config.yaml resolves its shared tracker values as --configfile does
    return validate_config(config, base=None if path.resolve() == DEFAULT_CONFIG else DEFAULT_CONFIG)


def settings_from_section(cls: type, section: dict[str, Any]):
    """A settings dataclass from a stage's settings (lists become tuples), strictly.

    A key the dataclass does not know is an error naming the keys it knows, never dropped
    (:mod:`msdoas.settings` builds exactly these keys from the config; a by-hand
    ``--settings`` may leave keys out, which then take the dataclass defaults, the values
    of config.yaml).
    """
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(section) - set(known))
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown settings {unknown}. Allowed: "
                          f"{', '.join(known)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in section.items()})


class StageSettings:
    """Base of the stages' settings dataclasses: ``from_config`` reads a stage's settings
    (as :mod:`msdoas.settings` builds them) through :func:`settings_from_section`."""

    @classmethod
    def from_config(cls, section: dict[str, Any]):
        return settings_from_section(cls, section)
