"""Package trained runs as the shipped weights and write the model card's JSON.

    python docs/ship_weights.py --run runs/robust --name refiner.pt \\
        --command "python -m kstereo.train +experiment=robust" --minutes 23
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from omegaconf import OmegaConf

from kstereo.data.render import profile_seed
from kstereo.inference.weights import WEIGHTS_DIR, save_weights


def _data_description(data) -> str:
    if data.root:
        return f"{data.root} (training split)"
    first = profile_seed(data.profile, "training")
    val = profile_seed(data.profile, "validation")
    jitter = f", each also matched after {data.variants - 1} photometric jitter(s)" if data.variants > 1 else ""
    return (
        f"built-in rendered scenes, profile {data.profile}, {data.width}x{data.height}: {data.train_scenes} training "
        f"(seeds {first}-{first + data.train_scenes - 1}{jitter}), {data.val_scenes} validation "
        f"({val}-{val + data.val_scenes - 1})"
    )


def _calibration(checkpoint: Path, cfg, evidence: bool) -> tuple[float, ...]:
    """Fit p_out's Platt map (with ``evidence``: and the cue weights) on the run's validation split."""
    import hydra

    from kstereo.inference.weights import load_refiner
    from kstereo.training.calibration import fit_p_out_calibration

    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.prepare_data()
    datamodule.setup("validate")
    refiner, _ = load_refiner(checkpoint)
    cache = datamodule.val_cache
    records = (cache.record(i) for i in range(len(cache)))
    weights = fit_p_out_calibration(refiner, records, cfg.data.max_disparity, evidence=evidence)
    print("p_out calibration:", ", ".join(f"{w:.4f}" for w in weights))
    return weights


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True, help="hydra run folder (checkpoints/last.ckpt, logs/metrics.csv)")
    parser.add_argument("--name", required=True, help="file name under kstereo/weights/")
    parser.add_argument("--command", required=True, help="the command line that trained it")
    parser.add_argument("--minutes", type=float, required=True, help="wall-clock training time")
    parser.add_argument("--calibrate", action="store_true", help="fit p_out's Platt map on the validation split")
    parser.add_argument("--evidence", action="store_true", help="with --calibrate: the map reads cues and |delta|")
    args = parser.parse_args()
    run = Path(args.run)
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    rows = list(csv.DictReader(open(run / "logs" / "metrics.csv")))
    last_val = [r for r in rows if r.get("val/mae_validated")][-1]
    meta = {
        "command": args.command,
        "seed": int(cfg.seed),
        "data": _data_description(cfg.data),
        "training_minutes_2_cpu_cores": args.minutes,
        "epochs": int(last_val["epoch"]) + 1,
        "validation": {k.split("/")[1]: float(v) for k, v in last_val.items() if k.startswith("val/") and v},
        "levels": int(cfg.data.levels),
        "window": int(cfg.data.window),
    }
    changes = {}
    if args.calibrate:
        changes["p_out_calibration"] = list(_calibration(run / "checkpoints" / "last.ckpt", cfg, args.evidence))
        inputs = "logit, cues and |delta|" if args.evidence else "logit"
        scenes = cfg.data.val_scenes
        meta["p_out_calibration"] = f"logistic map on the {inputs}, fitted on the {scenes} validation scenes"
    path = save_weights(run / "checkpoints" / "last.ckpt", WEIGHTS_DIR / args.name, meta, changes)
    card_path = WEIGHTS_DIR / "model_card.json"
    card = json.loads(card_path.read_text()) if card_path.is_file() else {}
    card[args.name] = meta
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    print(path, path.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
