"""Package trained runs as the shipped weights and write the model card's JSON.

    python docs/ship_weights.py --run runs/apstereo --name refiner.pt
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from kstereo.inference.weights import WEIGHTS_DIR
from kstereo.inference.weights import save_weights as export_weights


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True, help="hydra run folder (checkpoints/last.ckpt, logs/metrics.csv)")
    parser.add_argument("--name", required=True, help="file name under kstereo/weights/")
    parser.add_argument("--command", required=True, help="the command line that trained it")
    parser.add_argument("--minutes", type=float, required=True, help="wall-clock training time")
    args = parser.parse_args()
    run = Path(args.run)
    rows = list(csv.DictReader(open(run / "logs" / "metrics.csv")))
    last_val = [r for r in rows if r.get("val/mae_validated")][-1]
    meta = {
        "command": args.command,
        "seed": 0,
        "data": "built-in rendered active-stereo scenes: 120 training (seeds 0-119), 8 validation (1000000-1000007)",
        "training_minutes_2_cpu_cores": args.minutes,
        "epochs": int(last_val["epoch"]) + 1,
        "validation": {k.split("/")[1]: float(v) for k, v in last_val.items() if k.startswith("val/") and v},
        "levels": 3,
        "window": 7,
    }
    path = export_weights(run / "checkpoints" / "last.ckpt", WEIGHTS_DIR / args.name, meta)
    card_path = WEIGHTS_DIR / "model_card.json"
    card = json.loads(card_path.read_text()) if card_path.is_file() else {}
    card[args.name] = meta
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    print(path, path.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
