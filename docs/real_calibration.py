"""Fold the selection's screens into a calibrated p_out, fitted and judged on the validation matrix.

    python docs/real_calibration.py --real-root ../shared/real/labelled \
        --output docs/results/real_calibration_validation
    python docs/real_calibration.py --real-root ../shared/real/labelled --split test --count 10 \
        --calibrations docs/results/real_calibration_validation/calibrations.json --output ...

The rule was fixed before any figure of it was seen (``docs/results/real_calibration.md``):
fit candidates A, B and C (:data:`CANDIDATES`) by weighted maximum likelihood on the validation
matrix's evaluable pixels (real validation scenes and renders, half the weight each), judge each
map ``p_out <= 0.05`` beside the current hard screens on the same matrix, and choose by
:func:`choose`. ``--ship`` writes the chosen calibration into the shipped weights' meta.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

_SOFT_SCREENS = ("logit", "near_edge", "beaten", "beaten_reach")
_MARGINS = ("peak_margin", "full_search_margin")
CANDIDATES = {
    "A": _SOFT_SCREENS,
    "B": (*_SOFT_SCREENS, *_MARGINS),
    "C": (*_SOFT_SCREENS, *_MARGINS, "logit*near_edge", "logit*beaten", "logit*beaten_reach"),
}
CURRENT = "hard screens"
RENDER_PROFILES = ("active", "sparse", "ambient", "passive", "lowlight", "randomised")
GROSS_CAP = 0.010
TIE = 0.005


def _judged(rows: dict[str, dict[str, dict]], key: str) -> tuple[bool, str, dict, list[str]]:
    """Both rules' common test of candidate ``key``: the real part's gross share under the cap,
    no render profile's over its cap, the real ECE no higher than the hard screens'; returns
    ``(passed, why, the real row)``."""
    renders = [d for d in rows if d != "real"]
    current, real = rows["real"][CURRENT], rows["real"][key]
    caps = {d: max(GROSS_CAP, rows[d][CURRENT]["gross1_validated"]) for d in renders}
    over = [d for d in renders if rows[d][key]["gross1_validated"] > caps[d]]
    ok = real["gross1_validated"] <= GROSS_CAP and not over and real["ece"] <= current["ece"]
    why = f"real density {real['density']:.3f}, > 1 px {real['gross1_validated']:.4f}, ECE {real['ece']:.4f}"
    return ok, why, real, over


def _decide(notes: list[str], admissible: dict, tie_key) -> tuple[str | tuple, list[str]]:
    """The admissible candidate with the highest real density, ties (within :data:`TIE`) broken by ``tie_key``."""
    if not admissible:
        return CURRENT, notes + ["- none admissible: the hard screens stay"]
    best = max(admissible.values())
    return min([k for k, d in admissible.items() if d >= best - TIE], key=tie_key), notes


def choose(rows: dict[str, dict[str, dict]]) -> tuple[str, list[str]]:
    """The rule on a validation matrix ``rows[dataset][candidate]``: the chosen candidate (or
    :data:`CURRENT`) and a line per candidate saying why it was kept or refused."""
    notes, admissible = [], {}
    for name in CANDIDATES:
        ok, why, real, over = _judged(rows, name)
        why += f" (hard screens: ECE {rows['real'][CURRENT]['ece']:.4f})"
        why += f"; renders over their cap: {', '.join(over) or 'none'}"
        notes.append(f"- {name}: {'admissible' if ok else 'refused'} ({why})")
        if ok:
            admissible[name] = real["density"]
    return _decide(notes, admissible, lambda n: len(CANDIDATES[n]))


THRESHOLDS = (0.01, 0.02, 0.03, 0.05)
ACTIVE_GOAL = {"mae_validated": 0.10, "density": 0.48, "gross1_validated": 0.001}  # issue 29's renders goal


def thresholded(name: str, t: float) -> str:
    return f"{name} t={t:g}"


def choose_thresholded(rows: dict[str, dict[str, dict]]) -> tuple[str, list[str]]:
    """The second rule (``docs/results/real_calibration.md``) on a validation matrix of the
    :data:`CANDIDATES` at every :data:`THRESHOLDS` beside :data:`CURRENT`."""
    notes, admissible = [], {}
    for name, t in ((n, t) for n in CANDIDATES for t in THRESHOLDS):
        key = thresholded(name, t)
        ok, why, real, over = _judged(rows, key)
        active = rows["active"][key]
        ok = ok and (
            active["mae_validated"] <= ACTIVE_GOAL["mae_validated"]
            and active["density"] >= ACTIVE_GOAL["density"]
            and active["gross1_validated"] <= ACTIVE_GOAL["gross1_validated"]
        )
        why += f"; active {active['mae_validated']:.3f} px, {active['density']:.3f}, {active['gross1_validated']:.4f}"
        why += f"; renders over their cap: {', '.join(over) or 'none'}"
        notes.append(f"- {key}: {'admissible' if ok else 'refused'} ({why})")
        if ok:
            admissible[(name, t)] = real["density"]
    chosen, notes = _decide(notes, admissible, lambda k: (len(CANDIDATES[k[0]]), -k[1]))
    return (chosen if chosen == CURRENT else thresholded(*chosen)), notes


def sweep(real_root: str, count: int, fitted: dict[str, dict], output: Path) -> dict[str, dict[str, dict]]:
    """The second rule's matrix ``rows[dataset][candidate]`` in one pass: every candidate shares
    the pair's match and refinement, and only its selection differs, so each pair is matched and
    refined once and each candidate's map is thresholded from the same maps. The figures are
    those of :func:`~kstereo.evaluation.evaluate_pairs` (the ``hard screens`` row and the t = 0.05
    rows reproduce the first rule's matrix): validated MAE (x scale), density over evaluable
    pixels, share of validated pixels off by > 1 px at the input's resolution, ECE of ``p_out``."""
    import torch
    from tqdm import tqdm

    from kstereo.evaluation.metrics import calibration
    from kstereo.evaluation.runner import evaluable_ground_truth
    from kstereo.inference import Selection, StereoPipeline
    from kstereo.inference.selection import ScreenCalibration

    base = StereoPipeline.from_pretrained(160, Selection(screen_calibration=None))
    cals = {n: ScreenCalibration(**c) for n, c in fitted.items()}
    rows: dict[str, dict[str, dict]] = {}
    for dataset, pairs in _validation_datasets(real_root, count):
        pooled: dict[str, list] = {"err": [], "scale": [], "p": {n: [] for n in (CURRENT, *cals)}, "hard": []}
        for pair in tqdm(pairs, desc=dataset, disable=None):
            d_max = int(pair.get("max_disparity") or 160)
            pipe = base.with_range(d_max)
            stage = pipe.match(pair["left"][None], pair["right"][None], all_maps=True)
            result = pipe.refine(stage)
            gt, known = evaluable_ground_truth(pair, pair.get("name", "?"), d_max)
            pooled["err"].append((result.disparity - gt).abs()[known])
            pooled["scale"].append(torch.full((int(known.sum()),), float(pair.get("scale", 1.0))))
            pooled["hard"].append(result.screened[known])
            pooled["p"][CURRENT].append(result.p_out[known])
            for name, cal in cals.items():
                folded = cal(result.p_out, result.raw_disparity, stage.peak_margin, stage.full_search_margin)
                pooled["p"][name].append(folded[known])
        err, scale = torch.cat(pooled["err"]), torch.cat(pooled["scale"])
        outlier = err > 1
        rows[dataset] = {CURRENT: _figures(err, scale, torch.cat(pooled["hard"]) <= 0.05, pooled["p"][CURRENT])}
        for name in cals:
            p = torch.cat(pooled["p"][name])
            ece = calibration(p, outlier)["ece"]
            for t in THRESHOLDS:
                rows[dataset][thresholded(name, t)] = {**_figures(err, scale, p <= t, None), "ece": ece}
        print(dataset, {k: {m: round(v, 4) for m, v in r.items()} for k, r in rows[dataset].items()}, flush=True)
    (output / "sweep.json").write_text(json.dumps(rows, indent=1))
    return rows


def _figures(err, scale, validated, p_out) -> dict[str, float]:
    from kstereo.evaluation.metrics import calibration

    share = max(int(validated.sum()), 1)
    out = {
        "mae_validated": float((err * scale)[validated].mean()) if validated.any() else float("nan"),
        "density": float(validated.float().mean()),
        "gross1_validated": float(((err > 1) & validated).sum() / share),
    }
    if p_out is not None:
        import torch

        out["ece"] = calibration(torch.cat(p_out), err > 1)["ece"]
    return out


def _validation_datasets(real_root: str, count: int):
    from kstereo.evaluation.datasets import real_pairs, real_split, rendered_pairs

    for profile in RENDER_PROFILES:
        yield profile, rendered_pairs(count, 480, 640, profile, "validation")
    names = [p.name for p in Path(real_root).iterdir() if (p / "meta.json").is_file()]
    yield "real", real_pairs(real_root, real_split(names)["validation"])


def validation_pairs(real_root: str, count: int) -> dict[str, list[dict]]:
    """The validation matrix's pairs by group: ``real`` and ``renders``."""
    from kstereo.evaluation.datasets import real_pairs, real_split, rendered_pairs

    names = [p.name for p in Path(real_root).iterdir() if (p / "meta.json").is_file()]
    renders = [pair for profile in RENDER_PROFILES for pair in rendered_pairs(count, 480, 640, profile, "validation")]
    return {"real": list(real_pairs(real_root, real_split(names)["validation"])), "renders": renders}


def fit_candidates(real_root: str, count: int) -> dict[str, dict]:
    """Each candidate's calibration (as a dict), fitted on the validation matrix."""
    from tqdm import tqdm

    from kstereo.inference import Selection, StereoPipeline
    from kstereo.inference.selection import SCREEN_FEATURES
    from kstereo.training.screen_calibration import ScreenEvidence, fit_screen_calibration, screen_evidence

    pipe = StereoPipeline.from_pretrained(160, Selection(screen_calibration=None))
    evidence: dict[str, list[ScreenEvidence]] = {}
    for group, pairs in validation_pairs(real_root, count).items():
        evidence[group] = [
            screen_evidence(pipe, pair, SCREEN_FEATURES, seed=i) for i, pair in enumerate(tqdm(pairs, desc=group))
        ]
    fitted = {}
    for name, features in CANDIDATES.items():
        columns = [SCREEN_FEATURES.index(f) for f in features]
        picked = {g: [e._replace(features=e.features[:, columns]) for e in ev] for g, ev in evidence.items()}
        fitted[name] = asdict(fit_screen_calibration(picked, features, pipe))
        print(name, fitted[name])
    return fitted


def ship(calibration: dict, name: str) -> None:
    """Write candidate ``name``'s ``calibration`` into the shipped weights' meta."""
    store_calibration(calibration, f"candidate {name} of docs/results/real_calibration.md")


def store_calibration(calibration: dict, what: str) -> None:
    """Write ``calibration`` (fitted on the validation matrix, as ``what`` says) into the shipped
    weights' meta; the state dict is unchanged."""
    from kstereo.inference.weights import load_weights, save_weights, shipped_weights

    path = shipped_weights()
    config, _ = load_weights(path)
    meta = {k: v for k, v in config.items() if k != "model"}
    meta["screen_calibration"] = calibration
    meta["screen_calibration_fit"] = (
        f"{what}: fitted on the validation matrix "
        "(11 real validation scenes + 4 validation scenes of 6 render profiles, half the weight each)"
    )
    save_weights(path, path, meta=meta)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-root", required=True)
    parser.add_argument("--output", default="docs/results/real_calibration_validation")
    parser.add_argument("--count", type=int, default=4, help="scenes per render profile")
    parser.add_argument("--split", default="validation", choices=("validation", "test"))
    parser.add_argument("--calibrations", default=None, help="calibrations.json of a validation run (test: required)")
    parser.add_argument("--only", nargs="*", default=None, help="test: these candidates only")
    parser.add_argument("--ship", default=None, help="write this candidate into the shipped weights")
    parser.add_argument("--thresholds", action="store_true", help="the second rule: every candidate at each threshold")
    args = parser.parse_args()

    from kstereo.core.memory import reuse_freed_memory
    from kstereo.evaluation.domains import domain_matrix
    from kstereo.inference import Selection, StereoPipeline

    reuse_freed_memory()
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    if args.calibrations:
        fitted = json.loads(Path(args.calibrations).read_text())
    elif args.split == "test":
        raise SystemExit("--split test needs --calibrations from the validation run")
    else:
        fitted = fit_candidates(args.real_root, args.count)
        (output / "calibrations.json").write_text(json.dumps(fitted, indent=2))
    if args.ship:
        ship(fitted[args.ship], args.ship)
        print(f"wrote candidate {args.ship} into the shipped weights' meta")
        return
    if args.thresholds and args.split == "validation":  # the second rule, in one pass
        winner, notes = choose_thresholded(sweep(args.real_root, args.count, fitted, output))
        lines = ["# The second rule's decision", "", *notes, "", f"Chosen: {winner}", ""]
        (output / "decision.md").write_text("\n".join(lines))
        print("\n".join(notes), f"\nchosen: {winner}", sep="\n")
        return
    thresholds = THRESHOLDS if args.thresholds else (0.05,)
    selections = {
        (thresholded(n, t) if args.thresholds else n): Selection(t, screen_calibration=c)
        for n, c in fitted.items()
        for t in thresholds
    }
    selections[CURRENT] = Selection(screen_calibration=None)
    names = [CURRENT, *(k for k in selections if k != CURRENT)] if args.only is None else args.only
    base = StereoPipeline.from_pretrained(160, selections[CURRENT])
    shape = {"window": base.matcher.window, "levels": base.matcher.levels}  # one refiner: refined once per pair
    pipelines = {n: StereoPipeline(base.refiner, 160, selections[n], **shape) for n in names}
    domain_matrix(pipelines, output, args.count, split=args.split, real_root=args.real_root)
    if args.split == "validation":
        rows = json.loads((output / "domains.json").read_text())
        winner, notes = (choose_thresholded if args.thresholds else choose)(rows)
        lines = ["# The rule's decision", "", *notes, "", f"Chosen: {winner}", ""]
        (output / "decision.md").write_text("\n".join(lines))
        print("\n".join(notes), f"\nchosen: {winner}", sep="\n")


if __name__ == "__main__":
    main()
