"""Tune the outlier branch on real validation scenes, judged by two-fold cross-validation.

    python docs/real_outlier_tuning.py --real-root ../shared/real/labelled --output docs/results/real_outlier_tuning

The rule was fixed before any figure of it was seen (``docs/results/real_outlier_tuning/README.md``):
model A is tuned on fold A's real validation scenes plus training-split renders, model B on
fold B's, model "all" on every real validation scene; each real scene is judged with the model
not tuned on it, the renders' validation scenes with model "all", each candidate ``(weights,
threshold)`` with today's hard screens. Writes ``decision.md``, ``results.json`` and
``refiner_tuned.pt`` (model "all", loadable by ``--checkpoint``) to the output folder. The test
part is measured afterwards by ``python -m kstereo.evaluate``, for the chosen and the default.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

PROFILES = ("active", "sparse", "ambient", "passive", "lowlight", "randomised")
THRESHOLDS = (0.01, 0.02, 0.03, 0.05)  # the first rule; the second adds 0.035, 0.04, 0.045
TUNING_RENDERS, JUDGED_RENDERS = 2, 4  # the third rule tunes on 6 renders per profile
GROSS_CAP, ECE_SLACK, ACTIVE_MAE, TIE = 0.010, 0.005, 0.10, 0.005
DEFAULT = ("shipped", 0.05)


def folds(names: list[str]) -> dict[str, list[str]]:
    """Fold A: the even positions of the sorted names; fold B: the odd ones."""
    ordered = sorted(names)
    return {"A": ordered[0::2], "B": ordered[1::2]}


def scene_record(pipe, pair: dict, group: str) -> dict:
    """One scene's branch features (labels on the pixels the hard screens pass) and what the
    figures need: the refined disparity's error and the evaluable pixels."""
    from kstereo.evaluation.runner import evaluable_ground_truth
    from kstereo.training.outlier_tuning import pair_features

    scene = pair_features(pipe, pair)
    d_max = int(pair.get("max_disparity") or pipe.max_disparity)
    gt, known = evaluable_ground_truth(pair, repr(pair["name"]), d_max)
    err = (scene.disparity - gt).abs()
    return {"name": pair["name"], "group": group, "scene": scene, "err": err, "known": known,
            "scale": float(pair.get("scale", 1.0))}  # fmt: skip


def figures(records: list[dict], p_outs: list[torch.Tensor], t: float) -> dict:
    """Pooled density, share > 1 px, validated MAE (reporting units) and ECE of ``p_out``."""
    from kstereo.evaluation.metrics import calibration

    known = sum(int(r["known"].sum()) for r in records)
    kept = gross = 0
    abs_err = 0.0
    ps, outs = [], []
    for r, p in zip(records, p_outs, strict=True):
        validated = r["scene"].counted & (p <= t)  # evaluable, past the hard screens, p_out <= t
        kept += int(validated.sum())
        gross += int((validated & (r["err"] > 1)).sum())
        abs_err += float((r["err"] * r["scale"])[validated].sum())
        ps.append(p[r["known"]])
        outs.append(r["err"][r["known"]] > 1)
    ece = calibration(torch.cat(ps), torch.cat(outs))["ece"]
    return {"density": kept / max(known, 1), "gross1": gross / max(kept, 1),
            "mae": abs_err / max(kept, 1), "ece": ece, "validated": kept, "evaluable": known}  # fmt: skip


def weights_of(groups: list[str]) -> list[float]:
    """Each scene the same weight within its group, the groups half each, the mean weight 1."""
    counts = {g: groups.count(g) for g in set(groups)}
    return [len(groups) / (len(counts) * counts[g]) for g in groups]


def tune(refiner, records: list[dict]):
    from kstereo.training.outlier_tuning import tune_outlier_branch

    groups = [r["group"] for r in records]
    return tune_outlier_branch(refiner, [r["scene"] for r in records], weights_of(groups), progress=True)


def p_out_of(refiner, record: dict) -> torch.Tensor:
    from kstereo.training.outlier_tuning import branch_p_out

    with torch.no_grad():
        return branch_p_out(refiner, record["scene"])


def judge(table: dict) -> tuple[tuple[str, float], list[str]]:
    """The rule on ``table[(weights, t)] = {"real": ..., profile: ...}``."""
    base = table[DEFAULT]
    notes, admissible = [], {}
    for (weights, t), rows in table.items():
        real = rows["real"]
        over = [p for p in PROFILES if rows[p]["gross1"] > max(GROSS_CAP, base[p]["gross1"])]
        ok = real["gross1"] <= GROSS_CAP and real["ece"] <= base["real"]["ece"] + ECE_SLACK and not over
        ok &= rows["active"]["mae"] <= max(ACTIVE_MAE, base["active"]["mae"])
        notes.append(
            f"- {weights}, t = {t}: {'admissible' if ok else 'refused'} (real density {real['density']:.4f}, "
            f"> 1 px {real['gross1']:.4f}, ECE {real['ece']:.4f}; active MAE {rows['active']['mae']:.4f}; "
            f"renders over their cap: {', '.join(over) or 'none'})"
        )
        if ok:
            admissible[(weights, t)] = real["density"]
    if not admissible:
        return DEFAULT, notes + ["- none admissible: the shipped weights and t = 0.05 stay"]
    best = max(admissible.values())
    tied = [c for c, d in admissible.items() if d >= best - TIE]
    return min(tied, key=lambda c: (sum(a != b for a, b in zip(c, DEFAULT, strict=True)), -admissible[c])), notes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-root", required=True)
    parser.add_argument("--output", default="docs/results/real_outlier_tuning")
    parser.add_argument("--thresholds", type=float, nargs="+", default=THRESHOLDS, help="the candidates' t")
    parser.add_argument("--renders", type=int, default=TUNING_RENDERS, help="tuning renders per profile")
    args = parser.parse_args()

    from kstereo.core.memory import reuse_freed_memory
    from kstereo.evaluation.datasets import real_pairs, real_scene_index, real_split, rendered_pairs
    from kstereo.inference import StereoPipeline
    from kstereo.inference.weights import load_weights, save_weights, shipped_weights
    from kstereo.training.outlier_tuning import branch_state

    reuse_freed_memory()
    torch.manual_seed(0)
    start = time.perf_counter()
    pipe = StereoPipeline.from_pretrained(160)
    refiner = pipe.refiner
    names = real_split(list(real_scene_index(args.real_root)))["validation"]
    fold_of = {n: f for f, members in folds(names).items() for n in members}
    real = [scene_record(pipe, p, "real") for p in real_pairs(args.real_root, names)]
    tuning = [scene_record(pipe, p, "renders") for prof in PROFILES
              for p in rendered_pairs(args.renders, profile=prof, split="training")]  # fmt: skip
    judged = {prof: [scene_record(pipe, p, prof)
                     for p in rendered_pairs(JUDGED_RENDERS, profile=prof, split="validation")]
              for prof in PROFILES}  # fmt: skip
    print(f"features of {len(real)} real, {len(tuning)} tuning and {sum(map(len, judged.values()))} judged "
          f"render scenes in {time.perf_counter() - start:.0f} s", flush=True)  # fmt: skip

    models = {f: tune(refiner, [r for r in real if fold_of[r["name"]] == f] + tuning) for f in ("A", "B")}
    models["all"] = tune(refiner, real + tuning)
    print(f"tuned three models by {time.perf_counter() - start:.0f} s", flush=True)

    held_out = {"shipped": [p_out_of(refiner, r) for r in real],
                "tuned": [p_out_of(models["B" if fold_of[r["name"]] == "A" else "A"], r) for r in real]}  # fmt: skip
    renders = {w: {prof: [p_out_of(m, r) for r in judged[prof]] for prof in PROFILES}
               for w, m in (("shipped", refiner), ("tuned", models["all"]))}  # fmt: skip
    table = {
        (w, t): {"real": figures(real, held_out[w], t), **{p: figures(judged[p], renders[w][p], t) for p in PROFILES}}
        for w in ("shipped", "tuned") for t in args.thresholds
    }  # fmt: skip
    per_scene = {f"{w}, t = {t}": {r["name"]: figures([r], [p], t) for r, p in zip(real, held_out[w], strict=True)}
                 for w in ("shipped", "tuned") for t in args.thresholds}  # fmt: skip
    chosen, notes = judge(table)

    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    config, _ = load_weights(shipped_weights())
    meta = {k: v for k, v in config.items() if k != "model"}
    meta["outlier_tuning"] = {"rule": "docs/results/real_outlier_tuning/README.md", "real_scenes": sorted(names),
                              "renders_per_profile": args.renders, "profiles": list(PROFILES)}  # fmt: skip
    for name, model in models.items():  # "all" is the candidate; A and B let the judging be rerun
        suffix = "" if name == "all" else f"_{name}"
        save_weights(
            shipped_weights(), output / f"refiner_tuned{suffix}.pt", meta=meta, state_changes=branch_state(model)
        )
    results = {"table": {f"{w}, t = {t}": rows for (w, t), rows in table.items()}, "per_scene": per_scene,
               "folds": folds(names), "chosen": list(chosen), "seconds": time.perf_counter() - start}  # fmt: skip
    (output / "results.json").write_text(json.dumps(results, indent=1))
    lines = ["# The rule's decision", "", *notes, "", f"Chosen: {chosen[0]} weights, t = {chosen[1]}", ""]
    (output / "decision.md").write_text("\n".join(lines))
    print("\n".join(lines), f"{time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
