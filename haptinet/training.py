"""``haptinet dataset`` and ``haptinet train``: the commands around the ILMP's data and model."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from harness.parallel import default_workers
from harness.progress import ProgressLine


def add_parsers(sub: Any) -> None:
    d = sub.add_parser(
        "dataset",
        help="record ILMP training trials from the simulated population",
        description="Record single-user loaded tracking trials (the paper's training data) and, "
        "optionally, cooperative trials recorded with CVMP over a spread of delays. Writes one "
        ".npz per trial and a manifest.json (format in predictors/dataset.py).",
    )
    d.add_argument("--out", type=Path, required=True, help="dataset directory")
    d.add_argument("--trials", type=int, default=200, help="single-user trials (default: 200)")
    d.add_argument("--seed", type=int, default=1, help="dataset seed (default: 1)")
    d.add_argument("--coop-trials", type=int, default=0, help="3-user haptic co-op trials")
    d.add_argument("--coop-delays-ms", default="0,10,30,50", help="delays drawn for co-op trials")
    d.add_argument("--seconds", type=float, default=20.0, help="trial length (default: 20)")
    d.add_argument("--population", choices=("healthy", "patient"), default="healthy")
    d.add_argument(
        "--coop-predictor",
        default="cvmp",
        help="compensation while recording co-op trials (default: cvmp; ilmp records the "
        "partners a trained model meets in the loop)",
    )
    d.add_argument("--model", type=Path, default=None, help="ILMP model for --coop-predictor ilmp")
    d.add_argument("--workers", type=int, default=default_workers())
    d.set_defaults(func=cmd_dataset)

    t = sub.add_parser(
        "train",
        help="train the ILMP (user-motion and box-motion MLPs) with torch",
        description="Train both ILMP networks on a dataset (eq. 5), seeded, with a by-trial "
        "validation split and early stopping, and save one model file with the feature layout, "
        "normalisation and guard.",
    )
    t.add_argument(
        "--data", type=Path, nargs="+", required=True, help="dataset directories (one or more)"
    )
    t.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--horizon", type=int, default=10, help="predicted T_net steps (default: 10)")
    t.add_argument("--hidden", default="128,128", help="hidden layer sizes (default: 128,128)")
    t.add_argument("--epochs", type=int, default=80)
    t.add_argument("--patience", type=int, default=8, help="early-stopping patience (epochs)")
    t.add_argument(
        "--paper-features",
        action="store_true",
        help="the paper's inputs only (no handle-force history)",
    )
    t.set_defaults(func=cmd_train)


def cmd_dataset(args: argparse.Namespace) -> int:
    from haptinet.recording import Recipe, record_dataset

    if args.trials < 0 or args.coop_trials < 0 or args.trials + args.coop_trials == 0:
        raise SystemExit("haptinet: ask for at least one trial (--trials / --coop-trials)")
    recipe = Recipe(
        seed=args.seed,
        trials=args.trials,
        coop_trials=args.coop_trials,
        coop_delays_ms=tuple(float(v) for v in args.coop_delays_ms.split(",") if v.strip()),
        seconds=args.seconds,
        population=args.population,
        coop_predictor=args.coop_predictor,
        model_path=str(args.model) if args.model else None,
    )
    path = record_dataset(args.out, recipe, args.workers)
    print(f"wrote {path}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from predictors.dataset import DatasetError, load_dataset, read_manifest
    from predictors.features import box_spec, user_spec
    from predictors.ilmp import GuardParams
    from predictors.model_file import ModelBundle, save_model
    from predictors.train import train_channel

    try:
        manifests = [read_manifest(d) for d in args.data]
        records = [rec for d in args.data for rec in load_dataset(d)]
    except DatasetError as exc:
        raise SystemExit(f"haptinet: {exc}") from None
    hidden = tuple(int(v) for v in args.hidden.split(",") if v.strip())
    reports = {}
    models = {}
    for name, spec in (
        ("proxy", user_spec(args.paper_features, args.horizon)),
        ("box", box_spec(args.paper_features, args.horizon)),
    ):
        bar = ProgressLine(f"train {name:>5}")
        models[name], reports[name] = train_channel(
            spec,
            records,
            seed=args.seed,
            hidden=hidden,
            epochs=args.epochs,
            patience=args.patience,
            progress=bar,
        )
        bar(1.0, "done")
    training = {
        "command": f"haptinet train --data {' '.join(str(d) for d in args.data)} "
        f"--out {args.out} --seed {args.seed} "
        f"--horizon {args.horizon} --hidden {args.hidden}"
        + (" --paper-features" if args.paper_features else ""),
        "datasets": [
            {
                "content_sha256": m["content_sha256"],
                "recipe": m.get("recipe", {}),
                "trials": len(m["trials"]),
            }
            for m in manifests
        ],
        "reports": {
            k: {kk: vv for kk, vv in v.items() if kk != "history"} for k, v in reports.items()
        },
    }
    bundle = ModelBundle(models["proxy"], models["box"], GuardParams().to_json(), training)
    save_model(args.out, bundle)
    for name, rep in reports.items():
        print(
            f"{name:>5}: validation RMS error {rep['val_rms_mm_s']:.2f} mm/s over the next "
            f"{args.horizon} velocities (CVMP: {rep['cvmp_val_rms_mm_s']:.2f} mm/s), "
            f"best epoch {rep['best_epoch']}/{rep['epochs_run']}, {rep['samples_train']} samples"
        )
    print(f"wrote {args.out}")
    return 0
