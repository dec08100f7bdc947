"""A deterministic, MOT17-like synthetic dataset written in the real MOTChallenge layout.

``<root>/{train,test}/SYN-NN-{DPM,FRCNN,SDP}/{seqinfo.ini, img1/*.jpg, gt/gt.txt, det/det.txt}``:
the three detector copies of a sequence share images (hard links) and gt, as in MOT17, and
differ in det.txt. Every sequence is drawn from ``numpy.random.SeedSequence([seed, index])``,
so one sequence can be regenerated alone and the same seed gives byte-identical files.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from msdoas.mot.formats import GT_COLUMNS, SeqInfo, write_det, write_gt, write_seqinfo
from msdoas.mot.sequences import preferred_detector
from msdoas.synth.detectors import PROFILES, detect
from msdoas.synth.render import (compose, draw_occluder, draw_person, place,
                                 render_background, visible_box)
from msdoas.synth.world import FACINGS, Camera, Entity, WorldSettings, make_camera, simulate

from msdoas.config import StageSettings

log = logging.getLogger(__name__)

# The folder of the synthetic tracker-validation sequences: people no model learns from,
# tracked only to choose the tracker's settings (the ``tune`` target), never scored as test.
VAL_SPLIT = "val"


@dataclass(frozen=True)
class SynthSettings(StageSettings):
    """The ``synth`` section of config.yaml (see workflow/schemas/config.schema.yaml)."""

    train_sequences: int = 7
    test_sequences: int = 7
    val_sequences: int = 3
    frames: tuple[int, int] = (200, 300)
    people: tuple[int, int] = (14, 22)
    image_size: tuple[int, int] = (960, 540)
    small_image_size: tuple[int, int] = (640, 480)
    moving_camera_per_split: int = 1
    lookalike_fraction: float = 0.2
    reentry_fraction: float = 0.15
    group_fraction: float = 0.25
    noise_sigma: float = 4.0
    jpeg_quality: int = 88
    detectors: tuple[str, ...] = ("DPM", "FRCNN", "SDP")



@dataclass(frozen=True)
class SequencePlan:
    """What one sequence will look like; cheap to compute, fixed by seed and index."""

    name: str
    split: str
    index: int
    frames: int
    width: int
    height: int
    fps: int
    moving_camera: bool
    world: WorldSettings


def _sequence_rng(seed: int, index: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index, stream]))


def plan_sequences(settings: SynthSettings, seed: int) -> list[SequencePlan]:
    """Every sequence of the world: train/, test/, then val/ (the tracker's validation
    sequences, numbered after the test ones so that adding them renumbers nothing)."""
    plans = []
    index = 0
    for split, count in (("train", settings.train_sequences), ("test", settings.test_sequences),
                         (VAL_SPLIT, settings.val_sequences)):
        for k in range(count):
            rng = _sequence_rng(seed, index, 0)
            # The first sequence of a split gets the moving camera and the third the small
            # 640x480 frame (as MOT17-05/06): fixed by position, not by the split's size.
            moving = k == 0 and settings.moving_camera_per_split > 0
            small = k == 2
            width, height = settings.small_image_size if small else settings.image_size
            frames = int(rng.integers(settings.frames[0], settings.frames[1] + 1))
            fps = 14 if moving else 30
            people = int(rng.integers(settings.people[0], settings.people[1] + 1))
            world = WorldSettings(
                frames=frames, fps=fps, people=people,
                lookalike_fraction=settings.lookalike_fraction,
                reentry_fraction=settings.reentry_fraction,
                group_fraction=settings.group_fraction,
                static_people=int(rng.integers(0, 3)),
                mannequins=int(rng.random() < 0.4),
                occluders=int(rng.integers(2, 6)))
            plans.append(SequencePlan(name=f"SYN-{index + 1:02d}", split=split, index=index,
                                      frames=frames, width=int(width), height=int(height),
                                      fps=fps, moving_camera=moving, world=world))
            index += 1
    return plans


def job_to_json(plan: SequencePlan, settings: SynthSettings, seed: int) -> str:
    """Exactly what determines one sequence, as JSON (a Snakemake param: a change reruns it)."""
    return json.dumps({"seed": seed, "plan": asdict(plan),
                       "render": {"noise_sigma": settings.noise_sigma,
                                  "jpeg_quality": settings.jpeg_quality,
                                  "detectors": list(settings.detectors)}}, sort_keys=True)


def job_from_json(text: str) -> tuple[SequencePlan, SynthSettings, int]:
    job = json.loads(text)
    plan = dict(job["plan"])
    plan["world"] = WorldSettings(**plan["world"])
    render = dict(job["render"], detectors=tuple(job["render"]["detectors"]))
    return SequencePlan(**plan), SynthSettings(**render), int(job["seed"])


def build_world(plan: SequencePlan, seed: int) -> tuple[Camera, list[Entity]]:
    """Camera and entity paths of a sequence, without rendering (fast; used by tests)."""
    rng = _sequence_rng(seed, plan.index, 1)
    camera = make_camera(rng, plan.width, plan.height, plan.frames, plan.moving_camera)
    return camera, simulate(rng, camera, plan.world)


@dataclass
class SequenceStats:
    name: str
    frames: int
    identities: int
    gt_boxes: int
    detections: dict[str, int]
    seconds: float


def _render(plan: SequencePlan, settings: SynthSettings, seed: int, camera: Camera,
            entities: list[Entity], staging_images: Path, progress: bool
            ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Render every frame into ``staging_images`` (a folder renamed into place only when the
    whole sequence is written); return gt rows and the detector object table."""
    rng = _sequence_rng(seed, plan.index, 2)
    width, height = plan.width, plan.height
    pan_max = int(np.ceil(camera.pan_px.max())) + 2
    panorama, gain_map = render_background(rng, width + pan_max, height, camera.horizon,
                                           camera.cx + pan_max / 2)
    noise_bank = [np.round(rng.normal(0, settings.noise_sigma, size=(height, width, 3)))
                  .astype(np.int16) for _ in range(6)]
    params = [cv2.IMWRITE_JPEG_QUALITY, int(settings.jpeg_quality)]
    xs = np.stack([e.x for e in entities]) if entities else np.zeros((0, plan.frames))
    zs = np.stack([e.z for e in entities]) if entities else np.zeros((0, plan.frames))
    gt_rows: list[tuple] = []
    object_rows: list[tuple] = []
    for t in tqdm(range(plan.frames), desc=f"render {plan.name}", unit="frame",
                  disable=not progress, mininterval=2.0):
        offset = int(round(camera.pan_px[t]))
        background = panorama[:, offset:offset + width]
        present = np.flatnonzero(np.isfinite(xs[:, t]))
        present = present[np.argsort(-zs[present, t], kind="stable")]  # far to near
        u, v, scale = camera.project(xs[present, t], zs[present, t], t)
        sprites, owners = [], []
        for k, index in enumerate(present):
            entity = entities[index]
            gain = float(gain_map[int(np.clip(v[k], 0, height - 1)),
                                  int(np.clip(u[k] + offset, 0, width + pan_max - 1))])
            if entity.occluder is not None:
                size = max(entity.occluder.width_m, entity.occluder.height_m) * scale[k]
                if u[k] + size < 0 or u[k] - size > width:
                    continue
                image, mask, fx, fy = draw_occluder(entity.occluder, scale[k], gain)
            else:
                person_h = entity.appearance.height_m * scale[k]
                if person_h < 12 or u[k] + person_h < 0 or u[k] - person_h > width \
                        or v[k] - person_h > height:
                    continue
                image, mask, fx, fy = draw_person(entity.appearance, person_h,
                                                  FACINGS[entity.facing[t]], entity.phase[t],
                                                  entity.stride[t], gain)
            sprites.append(place(image, mask, fx, fy, u[k], v[k]))
            owners.append(entity)
        composition = compose(background, sprites)
        frame_number = t + 1
        for k, (sprite, entity) in enumerate(zip(sprites, owners)):
            if entity.ident == 0:
                continue
            left, top, right, bottom = sprite.tight_box()
            if right < 0 or bottom < 0 or left >= width or top >= height:
                continue
            visibility = composition.visible[k] / max(1, composition.area[k])
            gt_rows.append((frame_number, entity.ident, left + 1, top + 1, right - left + 1,
                            bottom - top + 1, entity.consider, entity.cls, visibility))
            vis = visible_box(composition, k, sprite) or (np.nan,) * 4
            object_rows.append((frame_number, entity.ident, left, top, right, bottom, *vis,
                                visibility))
        frame = cv2.GaussianBlur(composition.frame, (3, 3), 0.6)
        noisy = frame.astype(np.int16) + noise_bank[int(rng.integers(len(noise_bank)))]
        frame = np.clip(noisy, 0, 255).astype(np.uint8)
        ok, encoded = cv2.imencode(".jpg", frame, params)
        if not ok:  # pragma: no cover - OpenCV failure
            raise RuntimeError(f"JPEG encoding failed for frame {frame_number}")
        (staging_images / f"{frame_number:06d}.jpg").write_bytes(encoded.tobytes())
    gt = pd.DataFrame(gt_rows, columns=GT_COLUMNS)
    objects = pd.DataFrame(object_rows, columns=[
        "frame", "id", "left", "top", "right", "bottom", "vis_left", "vis_top", "vis_right",
        "vis_bottom", "visibility"])
    return gt, objects


def generate_sequence(plan: SequencePlan, settings: SynthSettings, seed: int,
                      root: str | Path, progress: bool = True) -> SequenceStats:
    """Write the detector copies of one sequence under ``root/<split>/``, atomically."""
    started = time.perf_counter()
    split_dir = Path(root) / plan.split
    split_dir.mkdir(parents=True, exist_ok=True)
    cv2.setNumThreads(1)
    camera, entities = build_world(plan, seed)
    staging = Path(tempfile.mkdtemp(prefix=f".{plan.name}.staging-", dir=split_dir))
    try:
        copies = list(settings.detectors)
        names = {d: f"{plan.name}-{d}" for d in copies}
        primary = preferred_detector(copies)
        image_dir = staging / names[primary] / "img1"
        image_dir.mkdir(parents=True)
        gt, objects = _render(plan, settings, seed, camera, entities, image_dir, progress)
        counts = {}
        for k, detector in enumerate(copies):
            folder = staging / names[detector]
            if detector != primary:
                (folder / "img1").mkdir(parents=True)
                for image in sorted(image_dir.iterdir()):
                    target = folder / "img1" / image.name
                    try:
                        os.link(image, target)
                    except OSError:
                        shutil.copyfile(image, target)
            (folder / "gt").mkdir()
            (folder / "det").mkdir()
            write_gt(folder / "gt" / "gt.txt", gt)
            det_rng = _sequence_rng(seed, plan.index, 10 + k)
            det = detect(objects, camera, plan.frames, PROFILES[detector], det_rng, plan.fps)
            write_det(folder / "det" / "det.txt", det)
            counts[detector] = len(det)
            write_seqinfo(folder / "seqinfo.ini", SeqInfo(
                name=names[detector], im_dir="img1", frame_rate=plan.fps,
                seq_length=plan.frames, im_width=plan.width, im_height=plan.height,
                im_ext=".jpg"))
        for detector in copies:
            target = split_dir / names[detector]
            if target.exists():
                shutil.rmtree(target)
            os.replace(staging / names[detector], target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    stats = SequenceStats(name=plan.name, frames=plan.frames,
                          identities=int(gt["id"].nunique()), gt_boxes=len(gt),
                          detections=counts, seconds=time.perf_counter() - started)
    log.info("%s: %d frames, %d identities, %d gt boxes, detections %s, %.1f s", plan.name,
             stats.frames, stats.identities, stats.gt_boxes, counts, stats.seconds)
    return stats


# --------------------------------------------------------------------------- stage entries


def generate_job(job: str, root: str | Path, progress: bool = True) -> SequenceStats:
    """Stage synth as the rule runs it: one fully planned sequence (:func:`job_to_json`)."""
    plan, settings, seed = job_from_json(job)
    return generate_sequence(plan, settings, seed, root, progress=progress)


def generate_named(config: dict[str, Any], root: str | Path, names: list[str] | None = None,
                   seed: int | None = None, progress: bool = True) -> list[SequenceStats]:
    """Stage synth by hand: the config's planned sequences ``names`` (default all)."""
    from msdoas.errors import ConfigError
    seed = config["seed"] if seed is None else seed
    settings = SynthSettings.from_config(config["synth"])
    plans = plan_sequences(settings, seed)
    wanted = set(names or [p.name for p in plans])
    unknown = wanted - {p.name for p in plans}
    if unknown:
        raise ConfigError(f"unknown sequence(s) {sorted(unknown)}; planned: "
                          f"{', '.join(p.name for p in plans)}")
    return [generate_sequence(plan, settings, seed, root, progress=progress)
            for plan in plans if plan.name in wanted]
