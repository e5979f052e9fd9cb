"""Refining the candidates alone against refining every pixel, on the validation matrix.

    python docs/candidates_check.py --real-root ../shared/real/labelled --output docs/results/candidates_validation

For each scene of the validation matrix (``count`` validation scenes of each render profile and
of the training mixture at 640x480, searched to 160, and the real validation scenes, each
searched to its ``ndisp``), the shipped weights with the CLI defaults run twice on one matching
stage: ``StereoPipeline(candidates_only=True)`` (the default) and ``candidates_only=False``.
Per scene: the share of pixels that are candidates (no hard screen refuses them) and that the
fused refiner computes (the candidates grown by the outlier head's reach), whether the validated
maps are identical (and how many pixels differ), the largest difference of the disparity and of
``p_out`` on the candidates, and the refining time of each (median of interleaved repeats).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch


def _ms(calls: dict, repeats: int) -> dict[str, float]:
    from kstereo.benchmarks.timing import interleaved_ms

    return interleaved_ms(calls, repeats)


def check_pair(pipes: dict, pair: dict, repeats: int) -> dict:
    """One scene's figures (``pipes``: ``candidates`` and ``everywhere`` of the same range)."""
    from kstereo.models import FusedRefiner

    some, every = pipes["candidates"], pipes["everywhere"]
    left, right = pair["left"][None], pair["right"][None]
    stage = some.match(left, right)
    a = some.select(stage, *some.predict(stage))
    b = every.select(stage, *every.predict(stage))
    candidates = some.candidates(stage)
    computed = FusedRefiner(some.refiner).computed(candidates, stage.match.disparity)
    differ = int((a.validated != b.validated).sum())
    ms = _ms({"candidates": lambda: some.predict(stage), "everywhere": lambda: every.predict(stage)}, repeats)
    return {
        "candidates": float(candidates.float().mean()),
        "computed": float(computed.float().mean()),
        "validated": float(a.validated.float().mean()),
        "validated_differ": differ,
        "disparity_diff": float((a.disparity - b.disparity)[candidates].abs().max()) if candidates.any() else 0.0,
        "p_out_diff": float((a.p_out - b.p_out)[candidates].abs().max()) if candidates.any() else 0.0,
        "ms_candidates": ms["candidates"],
        "ms_everywhere": ms["everywhere"],
    }


def main() -> None:
    from kstereo.benchmarks.roofline import cpu_description
    from kstereo.evaluation.domains import DOMAIN_PROFILES, _datasets
    from kstereo.inference import StereoPipeline

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-root", required=True)
    parser.add_argument("--count", type=int, default=2, help="validation scenes per render profile")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--output", default="docs/results/candidates_validation")
    args = parser.parse_args()
    from kstereo.core.memory import reuse_freed_memory

    torch.set_num_threads(2)
    reuse_freed_memory()  # as the CLIs do: a frame's freed buffers serve the next
    base = {"candidates": StereoPipeline.from_pretrained(160)}
    base["everywhere"] = StereoPipeline.from_pretrained(160, candidates_only=False)
    rows: dict[str, dict[str, dict]] = {}
    started = time.perf_counter()
    datasets = _datasets("validation", args.count, (480, 640), DOMAIN_PROFILES, (160, 80), args.real_root)
    for dataset, pairs, max_disparity in datasets:
        for pair in pairs:
            d_max = pair.get("max_disparity") or max_disparity
            pipes = {k: p.with_range(int(d_max)) for k, p in base.items()}
            rows.setdefault(dataset, {})[pair["name"]] = row = check_pair(pipes, pair, args.repeats)
            print(dataset, pair["name"], {k: round(v, 4) for k, v in row.items()}, flush=True)
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    (output / "candidates.json").write_text(json.dumps(rows, indent=2))
    lines = [
        "# Refining the candidates alone: the validation matrix",
        "",
        f"`python docs/candidates_check.py --real-root ../shared/real/labelled --count {args.count}`; shipped "
        f"weights, CLI defaults ({base['candidates'].selection.describe(7)}), 2 threads, "
        f"{cpu_description()}; {time.perf_counter() - started:.0f} s.",
        "",
        "| dataset | scene | candidates | computed | validated | map pixels that differ | max disparity diff "
        "| max p_out diff | refine ms, candidates | every pixel | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for dataset, scenes in rows.items():
        for name, r in scenes.items():
            lines.append(
                f"| {dataset} | {name} | {r['candidates']:.1%} | {r['computed']:.1%} | {r['validated']:.1%} "
                f"| {r['validated_differ']} | {r['disparity_diff']:.1e} | {r['p_out_diff']:.1e} "
                f"| {r['ms_candidates']:.0f} | {r['ms_everywhere']:.0f} "
                f"| {r['ms_everywhere'] / r['ms_candidates']:.2f}x |"
            )
    (output / "candidates.md").write_text("\n".join(lines) + "\n")
    print(output / "candidates.md")


if __name__ == "__main__":
    main()
