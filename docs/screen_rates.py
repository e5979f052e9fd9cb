"""Screened pixels get their cell's measured outlier rate as p_out: fit, judge, measure.

    python docs/screen_rates.py --real-root ../shared/real/labelled --output docs/results/screen_rates/validation
    python docs/screen_rates.py --real-root ../shared/real/labelled --split test --count 10 \
        --rates docs/results/screen_rates/validation/rates.json --output docs/results/screen_rates/test
    python docs/screen_rates.py --rates docs/results/screen_rates/validation/rates.json --ship

The rule was fixed before any figure of it was seen (``docs/results/screen_rates/README.md``):
fit the rates on the validation matrix (:func:`~kstereo.training.screen_calibration.fit_screen_rates`,
real validation scenes and renders half the weight each), adopt them if every cell's rate is
above 0.05 and the real part's pooled ECE is no higher than with the network's ``p_out``
(:func:`admissible`). The screens are the selection in force (the margins the edge rule chose).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from real_calibration import RENDER_PROFILES, store_calibration, validation_pairs
from real_calibration import _figures as map_figures

THRESHOLDS = (0.01, 0.02, 0.05, 0.1, 0.2)
DEFAULT_THRESHOLD = 0.05
NETWORK, RATES = "network p_out", "screen rates"
CELLS = ("near_edge", "beaten", "beaten_reach", "near_edge*beaten", "near_edge*beaten_reach")


def admissible(rates: dict[str, float], rows: dict[str, dict[str, dict]]) -> tuple[bool, list[str]]:
    """The rule: every cell that holds pixels has a rate above :data:`DEFAULT_THRESHOLD`, and the
    real part's pooled ECE with the rates is no higher than with the network's ``p_out``."""
    held = [c for c in CELLS if rates.get(f"share {c}", 0) > 0]
    low = [c for c in held if rates[c] <= DEFAULT_THRESHOLD]
    ece = rows["real"][RATES]["ece"], rows["real"][NETWORK]["ece"]
    notes = [f"- cell {c}: rate {rates[c]:.4f}, share {rates[f'share {c}']:.4f}" for c in held]
    notes.append(f"- cells at or below {DEFAULT_THRESHOLD}: {', '.join(low) or 'none'}")
    notes.append(f"- real pooled ECE: {ece[0]:.4f} with the rates, {ece[1]:.4f} with the network's p_out")
    return not low and ece[0] <= ece[1], notes


def _selection(args, calibration=None):
    from kstereo.inference import Selection

    return Selection(screen_calibration=calibration)  # the screens in force: the edge rule's choice


def fit(args) -> tuple[dict, dict[str, float]]:
    """The rates fitted on the validation matrix, as the calibration's fields and the cells' rates."""
    from dataclasses import asdict

    from tqdm import tqdm

    from kstereo.inference import StereoPipeline
    from kstereo.training.screen_calibration import RATE_EVIDENCE, fit_screen_rates, screen_evidence

    pipe = StereoPipeline.from_pretrained(160, _selection(args))
    evidence = {
        group: [screen_evidence(pipe, pair, RATE_EVIDENCE, seed=i) for i, pair in enumerate(tqdm(pairs, desc=group))]
        for group, pairs in validation_pairs(args.real_root, args.count).items()
    }
    calibration, rates = fit_screen_rates(evidence, pipe, {"real": 0.5, "renders": 0.5})
    return asdict(calibration), rates


def _datasets(split: str, real_root: str | None, count: int):
    from kstereo.evaluation.datasets import motorcycle_pairs, real_pairs, real_split, rendered_pairs

    for profile in RENDER_PROFILES:
        yield profile, rendered_pairs(count, 480, 640, profile, split), 160
    if split == "test":
        yield "motorcycle", motorcycle_pairs(), 80
    if real_root:
        names = [p.name for p in Path(real_root).iterdir() if (p / "meta.json").is_file()]
        yield "real", real_pairs(real_root, real_split(names)[split]), 160


def _figures(err, scale, p, validated) -> dict[str, float]:
    """The map's figures and ECE (:func:`real_calibration._figures`), and what a user who
    thresholds ``p`` at each of :data:`THRESHOLDS` gets."""
    row = map_figures(err, scale, validated, [p])
    outlier = err > 1
    for t in THRESHOLDS:
        kept = p <= t
        row[f"outlier share p<={t:g}"] = float((outlier & kept).sum() / max(int(kept.sum()), 1))
        row[f"kept p<={t:g}"] = float(kept.float().mean())
    return row


def measure(args, calibration: dict) -> tuple[dict[str, dict[str, dict]], dict[str, dict[str, float]]]:
    """Both ``p_out``s on every dataset of the split: ``rows[dataset][NETWORK | RATES]`` (the map
    of each at 0.05, the ECE over the evaluable pixels, the outlier share at each threshold) and
    each real scene's ECE and density."""
    import torch
    from tqdm import tqdm

    from kstereo.evaluation.runner import evaluable_ground_truth
    from kstereo.inference import StereoPipeline

    hard = StereoPipeline.from_pretrained(160, _selection(args))
    folded = StereoPipeline(hard.refiner, 160, _selection(args, calibration), window=hard.matcher.window,
                            levels=hard.matcher.levels)  # fmt: skip
    rows, scenes = {}, {}
    for dataset, pairs, default_range in _datasets(args.split, args.real_root, args.count):
        pooled = {"err": [], "scale": [], NETWORK: [], RATES: [], "hard map": [], "rates map": []}
        for pair in tqdm(list(pairs), desc=dataset, disable=None):
            d_max = int(pair.get("max_disparity") or default_range)
            a, b = hard.with_range(d_max), folded.with_range(d_max)
            stage = a.match(pair["left"][None], pair["right"][None], all_maps=True)
            disparity, p_out = a.predict(stage, everywhere=True)  # the evaluation's convention
            net, rated = a.select(stage, disparity, p_out), b.select(stage, disparity, p_out)
            gt, known = evaluable_ground_truth(pair, pair.get("name", "?"), d_max)
            err = (disparity - gt).abs()[known]
            parts = {"err": err, "scale": torch.full_like(err, float(pair.get("scale", 1.0))),
                     NETWORK: net.p_out[known], RATES: rated.p_out[known],
                     "hard map": net.validated[known], "rates map": rated.validated[known]}  # fmt: skip
            for k, v in parts.items():
                pooled[k].append(v)
            if dataset == "real":
                scenes[pair["name"]] = {
                    "ece network": _figures(err, parts["scale"], parts[NETWORK], parts["hard map"])["ece"],
                    "ece rates": _figures(err, parts["scale"], parts[RATES], parts["rates map"])["ece"],
                    "density": float(parts["hard map"].float().mean()),
                    "same map": bool(torch.equal(parts["hard map"], parts["rates map"])),
                }
        cat = {k: torch.cat(v) for k, v in pooled.items()}
        rows[dataset] = {
            NETWORK: _figures(cat["err"], cat["scale"], cat[NETWORK], cat["hard map"]),
            RATES: _figures(cat["err"], cat["scale"], cat[RATES], cat["rates map"]),
        }
        rows[dataset]["same map"] = bool(torch.equal(cat["hard map"], cat["rates map"]))
        print(dataset, json.dumps(rows[dataset]), flush=True)
    return rows, scenes


def _table(rows: dict, scenes: dict) -> list[str]:
    lines = ["| dataset | p_out | MAE validated | density | > 1 px | ECE | " + " | ".join(
        f"outliers at p<={t:g}" for t in THRESHOLDS) + " |", "|---" * (6 + len(THRESHOLDS)) + "|"]  # fmt: skip
    for dataset, row in rows.items():
        for name in (NETWORK, RATES):
            r = row[name]
            shares = " | ".join(f"{r[f'outlier share p<={t:g}']:.4f} ({r[f'kept p<={t:g}']:.3f})" for t in THRESHOLDS)
            lines.append(f"| {dataset} | {name} | {r['mae_validated']:.3f} | {r['density']:.3f} | "
                         f"{r['gross1_validated']:.4f} | {r['ece']:.4f} | {shares} |")  # fmt: skip
    if scenes:
        lines += [
            "",
            "| real scene | density | ECE, network p_out | ECE, screen rates | same map |",
            "|---|---|---|---|---|",
        ]
        lines += [f"| {n} | {s['density']:.3f} | {s['ece network']:.4f} | {s['ece rates']:.4f} | {s['same map']} |"
                  for n, s in sorted(scenes.items())]  # fmt: skip
    lines += ["", "In brackets: the share of the evaluable pixels with that p_out or less."]
    return lines


def ship(calibration: dict) -> None:
    """Write the rates into the shipped weights' meta (the state dict is unchanged)."""
    store_calibration(calibration, "screened pixels' measured outlier rates (docs/results/screen_rates/)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-root", default=None)
    parser.add_argument("--output", default="docs/results/screen_rates/validation")
    parser.add_argument("--count", type=int, default=4, help="scenes per render profile")
    parser.add_argument("--split", default="validation", choices=("validation", "test"))
    parser.add_argument("--rates", default=None, help="rates.json of the validation run (test, --ship: required)")
    parser.add_argument("--ship", action="store_true", help="write the rates into the shipped weights")
    args = parser.parse_args()

    from kstereo.core.memory import reuse_freed_memory

    reuse_freed_memory()
    output = Path(args.output)
    if args.rates:
        stored = json.loads(Path(args.rates).read_text())
    elif args.split == "test" or args.ship or not args.real_root:
        raise SystemExit("--split test and --ship need --rates from the validation run, which needs --real-root")
    else:
        output.mkdir(parents=True, exist_ok=True)
        calibration, rates = fit(args)
        stored = {"calibration": calibration, "rates": rates}
        (output / "rates.json").write_text(json.dumps(stored, indent=2))
    if args.ship:
        ship(stored["calibration"])
        print("wrote the screen rates into the shipped weights' meta")
        return
    output.mkdir(parents=True, exist_ok=True)
    rows, scenes = measure(args, stored["calibration"])
    (output / "rows.json").write_text(json.dumps({"rows": rows, "scenes": scenes}, indent=1))
    lines = [f"# Screen rates, {args.split}", "", *_table(rows, scenes), ""]
    if args.split == "validation":
        ok, notes = admissible(stored["rates"], rows)
        lines += ["## The rule's decision", "", *notes, "", f"Admissible: {ok}", ""]
        print("\n".join(notes), f"\nadmissible: {ok}", sep="\n")
    (output / "report.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
