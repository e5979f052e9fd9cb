"""Rendered splits on disk in the Active-Passive SimStereo layout, and the command line."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from kstereo.core.files import atomic_write
from kstereo.data.render.config import RENDERER_VERSION, RenderConfig, config_digest
from kstereo.data.render.profiles import PROFILE_NAMES, SPLIT_SEEDS, DomainRanges, get_profile, profile_seed
from kstereo.data.render.renderer import render_scene

__all__ = ["main", "split_digest", "write_split"]


def split_digest(config: RenderConfig | None = None, profile: str | DomainRanges = "active") -> str:
    """Digest of what a split renders: the renderer version, the base settings and the profile.

    ``active`` adds nothing (its ranges are empty), so its digest is the config's own.

    Example:
        >>> split_digest() == config_digest(), split_digest(profile="sparse") == split_digest()
        (True, False)
    """
    ranges = get_profile(profile)
    extra = () if ranges == DomainRanges("active") else (ranges,)
    return config_digest(config or RenderConfig(), *extra)


def _write_scene(folders: dict[str, Path], name: str, views: dict, bits: int) -> None:
    """One scene's files, each written atomically; the right disparity last (it marks completion).

    12-bit frames go into 16-bit PNGs (value ``k / 4095`` stored as ``round(k * 65535 / 4095)``);
    the passive RGB frames always into 8-bit PNGs (the PNG writer has no 16-bit colour).
    """
    from kstereo.data.io import write_image, write_pfm

    def image(folder: str, file: str, data: np.ndarray, depth: int = 8) -> None:
        with atomic_write(folders[folder] / file) as tmp:
            write_image(tmp, data, depth)

    container = 8 if bits == 8 else 16
    for side in ("left", "right"):
        image("nirColormanaged", f"{name}_{side}.png", views[side][0].numpy(), container)
        image("rgbColormanaged", f"{name}_{side}.png", views[f"{side}_rgb"].permute(1, 2, 0).numpy(), 8)
    image("masks", f"{name}_occlusion.png", views["occlusion"][0].numpy().astype(np.float32))
    image("masks", f"{name}_shadow.png", views["shadow"][0].numpy().astype(np.float32))
    for side, key in (("left", "disparity"), ("right", "disparity_right")):
        with atomic_write(folders["pfmDisp"] / f"{name}_{side}.pfm") as tmp:
            write_pfm(tmp, views[key][0].numpy())


def _check_manifest(root: Path, cfg: RenderConfig, profile: DomainRanges) -> None:
    """Refuse to add scenes to a split rendered by other code or settings; record ours in ``render.json``."""
    manifest = root / "render.json"
    digest = split_digest(cfg, profile)
    if manifest.is_file():
        found = json.loads(manifest.read_text()).get("digest")
        if found != digest:
            raise ValueError(
                f"{root} holds scenes rendered with digest {found}, not {digest} (renderer version "
                f"{RENDERER_VERSION}, profile {profile.name!r}, these settings): "
                "render into another folder or delete it"
            )
        return
    if any((root / "pfmDisp").glob("*.pfm")):
        raise ValueError(f"{root} holds scenes of an unknown renderer version (no render.json): delete it first")
    record = {"renderer_version": RENDERER_VERSION, "digest": digest, "profile": asdict(profile), "config": asdict(cfg)}
    with atomic_write(manifest) as tmp:
        tmp.write_text(json.dumps(record, indent=1))


def write_split(
    output: str | Path,
    count: int,
    split: str = "training",
    seed_offset: int | None = None,
    config: RenderConfig | None = None,
    progress: bool = True,
    profile: str | DomainRanges = "active",
) -> list[str]:
    """Render ``count`` scenes into the Active-Passive SimStereo layout under ``output/split``.

    Writes ``nirColormanaged/<name>_{left,right}.png`` (active), ``rgbColormanaged/...``
    (passive), ``pfmDisp/<name>_{left,right}.pfm`` and, beyond the real set's layout,
    ``masks/<name>_{occlusion,shadow}.png``. Seeds are disjoint per split and profile
    (:func:`~kstereo.data.render.profiles.profile_seed`: training from 0, validation from
    1,000,000, test from 2,000,000, plus 100,000 per profile index) unless ``seed_offset`` is
    given. Every file is written atomically and the right disparity last, so a killed run
    leaves no half-written scene behind and a rerun completes the split. ``render.json``
    records the renderer version, profile and settings; adding scenes of other ones to the
    split is an error.

    Example:
        >>> import tempfile
        >>> tiny = RenderConfig(height=24, width=32, min_disparity=2, max_disparity=8, supersample=1)
        >>> write_split(tempfile.mkdtemp(), 2, "validation", config=tiny, progress=False)
        ['scene1000000_0', 'scene1000001_0']
        >>> write_split(tempfile.mkdtemp(), 1, "test", config=tiny, progress=False, profile="lowlight")
        ['scene2400000_0']
    """
    cfg = config or RenderConfig()
    ranges = get_profile(profile)
    if seed_offset is not None:
        offset = seed_offset
    elif split in SPLIT_SEEDS and ranges.name in PROFILE_NAMES and ranges == get_profile(ranges.name):
        offset = profile_seed(ranges.name, split)
    else:
        offset = SPLIT_SEEDS.get(split, 3_000_000)
    root = Path(output) / split
    folders = {k: root / k for k in ("nirColormanaged", "rgbColormanaged", "pfmDisp", "masks")}
    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    _check_manifest(root, cfg, ranges)
    names = []
    iterator = range(count)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"rendering {split}", unit="scene")
    for i in iterator:
        seed = offset + i
        name = f"scene{seed:07d}_0"
        names.append(name)
        if (folders["pfmDisp"] / f"{name}_right.pfm").is_file():
            continue  # already complete (the right disparity is written last)
        scene_cfg = ranges.sample(seed, cfg)
        _write_scene(folders, name, render_scene(seed, scene_cfg), scene_cfg.bits)
    return names


def main(argv: list[str] | None = None) -> None:
    """``python -m kstereo.data.render``: render a split."""
    parser = argparse.ArgumentParser(
        prog="python -m kstereo.data.render",
        description="Render active-stereo scenes in the Active-Passive SimStereo layout.",
    )
    parser.add_argument("--output", required=True, help="dataset root")
    parser.add_argument("--count", type=int, required=True, help="number of scenes")
    parser.add_argument("--split", default="training", help="training, validation or test")
    parser.add_argument("--profile", default="active", choices=PROFILE_NAMES, help="renderer domain profile")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--bits", type=int, default=8, choices=(8, 12, 16), help="unless the profile draws them")
    parser.add_argument("--seed-offset", type=int, default=None, help="first seed (default: the split's and profile's)")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")
    cfg = RenderConfig(height=args.height, width=args.width, bits=args.bits)
    write_split(args.output, args.count, args.split, args.seed_offset, cfg, profile=args.profile)
