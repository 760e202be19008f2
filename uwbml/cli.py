"""The ``uwbml`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pydantic import ValidationError

from .errors import ConfigError, UwbmlError

__all__ = ["main", "build_parser"]


def _cmd_simulate(args) -> int:
    from .paths import resolve_config
    from .sim.config import load_simulation_config
    from .sim.simulator import run_simulation

    cfg = load_simulation_config(resolve_config(args.config, "experiments"), seed=args.seed)
    manifest = run_simulation(cfg, args.out, progress=not args.quiet, scheduler=args.scheduler)
    summary = {
        "out": str(args.out),
        "n_shards": manifest.get("n_shards"),
        "n_rows": manifest.get("n_rows"),
        "skipped": manifest.get("skipped"),
    }
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_demo(args) -> int:
    from .evaluation.demo import run_demo

    rep = run_demo(args.out, quick=args.quick, seed=args.seed, progress=not args.quiet, workers=args.workers)
    print(f"report: {Path(args.out) / 'report.md'} ({rep['runtime_s']} s)")
    return 0


def _cmd_import(args) -> int:
    from .io import ShardWriter
    from .io.importers import DATA_FOLDERS, IMPORTERS, read_csv_mapped
    from .paths import data_root

    fmt = args.format
    if fmt == "csv":
        if not args.map:
            raise ConfigError("uwbml import csv needs --map COLUMN_MAP.yaml (see configs/importers/example_csv_map.yaml)")
        if not args.src:
            raise ConfigError("uwbml import csv needs the CSV file: uwbml import csv FILE.csv --map MAP.yaml --out DIR")
        res = read_csv_mapped(args.src, args.map, delimiter=args.delimiter, decimal=args.decimal)
    else:
        if fmt not in IMPORTERS:
            raise ConfigError(f"unknown format {fmt!r}; known: {', '.join(sorted([*IMPORTERS, 'csv']))}")
        src = args.src or data_root(args.data_root) / DATA_FOLDERS.get(fmt, fmt)
        res = IMPORTERS[fmt](src, progress=not args.quiet)
    _plausible(res.frame, str(args.src or DATA_FOLDERS.get(fmt, fmt)))
    skipped = {k: int(v) for k, v in (res.counts.get("skipped") or {}).items()}
    writer = ShardWriter(args.out, dataset_name=fmt, meta={"format": fmt, "source": str(args.src or "data root")}, n_shards=1)
    writer.write_shard(0, res.frame, skipped=skipped)
    counts = {k: v for k, v in res.counts.items() if isinstance(v, (int, float, str, dict, list))}
    print(json.dumps({"out": str(args.out), "rows": len(res.frame), "counts": counts}, indent=2, default=str))
    return 0


def _cmd_diagnose(args) -> int:
    from .diagnosis import diagnose, write_diagnosis_report

    src = Path(args.data)
    df = _read_frame(args.data, "diagnose", diag="arrow")  # diag kept in Arrow: ~190 B/row less (issue 16)
    model = None
    if args.model:
        from .diagnosis.model import load_range_model

        model = load_range_model(args.model)
    try:
        rep = diagnose(df, model=model, max_steps=args.max_steps, groups=args.groups, rng=args.seed)
    except ValueError as exc:
        raise UwbmlError(f"{src}: {exc}") from None
    if "cir_re" in df.columns and df["cir_re"].notna().any() and not args.no_cir:
        from .diagnosis import cir_level_report

        rep["cir_level"] = cir_level_report(df, quick=args.quick_cir, rng=args.seed)
    path = write_diagnosis_report(rep, args.out, df=df)
    summary = {"report": str(path), "n_rows": rep["n_rows"], "excluded_rows": rep["excluded_rows"],
               "baseline_rmse_m": rep["baseline"]["rmse_m"], "final_rmse_m": rep["final"]["rmse_m"],
               "noise_floor_m": rep["noise_floor_m"], "verdict": rep["verdict"],
               "steps": [f"{s['effect']} ({s['explained']})" for s in rep["steps"]]}
    if "cir_level" in rep:
        c = rep["cir_level"]
        summary["cir_level"] = {k: {m: c[k].get(m) for m in ("distance", "auc")} for k in ("before", "after") if k in c}
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_label(args) -> int:
    from .io import ShardWriter
    from .labeling import label_dataset

    src = Path(args.data)
    df = _read_frame(args.data, "label")
    try:
        out, summary = label_dataset(df, h=args.h, dims=args.dims)
    except ValueError as exc:
        raise UwbmlError(f"{src}: {exc}") from None
    meta = {"command": "label", "source": str(src), "h": summary["h"], "dims": summary["dims"],
            "min_anchors": summary["min_anchors"], "epoch_columns": summary["epoch_columns"]}
    writer = ShardWriter(args.out, dataset_name="labels", meta=meta, n_shards=1)
    writer.write_shard(0, out)
    print(json.dumps({"out": str(args.out), **summary}, indent=2))
    return 0


def _parse_overrides(items) -> dict:
    import yaml

    out = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _cmd_calibrate(args) -> int:
    from .io import ShardWriter
    from .mitigation.calibration import calibrate, load_calibration

    if args.kind == "apply":
        if not args.data or len(args.data) != 2:
            raise ConfigError("usage: uwbml calibrate apply CALIBRATION.json DATA --out DIR")
        cal = load_calibration(args.data[0])
        raw = cal.to_dict().get("kind") == "antenna_delay"  # raw ranges in, plausible ranges out
        df = _read_frame(args.data[1], "calibrate apply", skip=_raw_range_checks() if raw else ())
        out = cal.apply(df)
        if raw:
            _plausible(out, f"{args.data[1]} after {args.data[0]}")
        writer = ShardWriter(args.out, dataset_name="calibrated", n_shards=1,
                             meta={"command": "calibrate apply", "calibration": str(args.data[0]), "source": str(args.data[1])})
        writer.write_shard(0, out)
        status = out["calibration_status"].value_counts().to_dict() if "calibration_status" in out else {}
        print(json.dumps({"out": str(args.out), "rows": len(out), "calibration_status": status}, indent=2))
        return 0
    if not args.data or len(args.data) != 1:
        raise ConfigError(f"usage: uwbml calibrate {args.kind} DATA --out DIR [--config CONFIG] [--set KEY=VALUE]")
    df = _read_frame(args.data[0], f"calibrate {args.kind}",
                     skip=_raw_range_checks() if args.kind == "antenna-delay" else ())
    cal = calibrate(args.kind, df, config=args.config, **_parse_overrides(args.set))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    d = cal.to_dict()
    (out / "calibration.json").write_text(json.dumps(d, indent=2) + "\n")
    print(json.dumps({"out": str(out / "calibration.json"), "kind": d.get("kind"), "rows": len(df)}, indent=2))
    return 0


#: check shard checksums on every read (``--no-verify`` turns it off)
VERIFY_SHARDS = True


#: refuse data whose units cannot be right (``--allow-implausible`` turns it off)
CHECK_PLAUSIBLE = True


def _plausible(df, source: str, skip: tuple[str, ...] = ()):
    if CHECK_PLAUSIBLE:
        from .io.plausibility import check_plausible

        check_plausible(df, source=source, skip=skip)
    return df


def _raw_range_checks() -> tuple[str, ...]:
    """Checks not run on raw ranges that still carry the antenna delays (metres too long by a constant)."""
    from .io.plausibility import RANGE_CHECKS

    return RANGE_CHECKS


def _read_frame(path: str, what: str, skip: tuple[str, ...] = (), diag: str = "dicts"):
    from .io import read_dataset, read_parquet

    src = Path(path)
    if not src.exists():
        raise ConfigError(f"{what}: no such file or directory: {src}")
    try:
        # every shard's SHA-256 against its manifest unless --no-verify (pages carry CRCs either way)
        df = read_dataset(src, verify=VERIFY_SHARDS, diag=diag) if src.is_dir() else read_parquet(src, diag=diag)
    except FileNotFoundError as exc:  # a directory without a shard manifest
        raise ConfigError(f"{what}: {exc}") from None
    return _plausible(df, str(src), skip)


def _cmd_train(args) -> int:
    from .models.training import load_train_config, train_predictor
    from .paths import resolve_config

    args.config = resolve_config(args.config, "models")
    cfg = load_train_config(args.config, seed=args.seed)
    if not args.quiet:
        print(f"[train] reading {args.data}", file=sys.stderr, flush=True)
    df = _read_frame(args.data, "train --data")
    try:
        predictor = train_predictor(cfg, df, progress=not args.quiet, source=str(args.data))
    except ValueError as exc:
        if isinstance(exc, UwbmlError):
            raise
        raise UwbmlError(f"{args.config}: {exc}") from None
    predictor.metadata["name"] = predictor.metadata.get("name") or Path(args.out).name
    path = predictor.save(args.out)
    meta = predictor.metadata
    summary = {
        "out": str(args.out),
        "metadata": str(path),
        "name": meta.get("name"),
        "devices": meta["devices"],
        "device_agnostic": meta["device_agnostic"],
        "representation": meta["representation"]["name"],
        "n_features": len(meta["features"]),
        "estimators": {h: (e or {}).get("name") for h, e in meta["estimators"].items()},
        "training_data": {k: meta["training_data"][k] for k in ("sha256", "n_rows", "n_sessions")},
        "metrics": meta["metrics"],
    }
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_adapt(args) -> int:
    import warnings

    from .models.predictor import Predictor

    p = Predictor.load(args.model_dir)
    df = _read_frame(args.data, "adapt --data")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the out-of-distribution share is in the record
        a = p.adapt(df, labels=True if args.labelled else None, seed=args.seed)
    a.metadata["name"] = f"{p.metadata.get('name') or Path(args.model_dir).name}-adapted"
    a.metadata.setdefault("adaptation", {})["data"] = str(args.data)
    a.save(args.out)
    print(json.dumps({"out": str(args.out), "adaptation": a.metadata["adaptation"]}, indent=2, default=str))
    return 0


def _cmd_export(args) -> int:
    if not args.onnx:
        raise ConfigError("export: choose a format (--onnx)")
    from .models.export import export_onnx

    frame = _read_frame(args.data, "export --data") if args.data else None
    rep = export_onnx(args.model_dir, out_dir=args.out, n_rows=args.rows, frame=frame)
    print(json.dumps({"out": str(Path(args.out) if args.out else Path(args.model_dir) / "onnx"),
                      "heads": rep["heads"]}, indent=2))
    return 0


def _cmd_evaluate(args) -> int:
    from .evaluation.cross_platform import run_evaluation

    rep = run_evaluation(args.config, args.out, quick=args.quick, progress=not args.quiet)
    summary = {"out": str(args.out), "report": str(Path(args.out) / "report.json")}
    if isinstance(rep, dict):
        summary["n_matrix_cells"] = len(rep.get("matrix") or [])
        for k in ("runtime_s", "sim_to_real"):
            if k in rep:
                summary[k] = rep[k]
    print(json.dumps(summary, indent=2, default=str))
    return 0


def _cmd_devices(args) -> int:
    from .devices import get_device, list_devices

    for d in list_devices():
        p = get_device(d)
        print(
            f"{p.id:8s} {p.name:28s} {p.phy:12s} fc {p.centre_freq_hz / 1e9:.3f} GHz  B {p.pulse_bandwidth_hz / 1e6:.0f} MHz "
            f"({p.bandwidth_definition_db:g} dB)  CIR {p.cir_taps} x {p.cir_period_ns:g} ns {p.cir_kind}"
        )
    return 0


def _cmd_run(args) -> int:
    from .experiments import describe, run_experiment

    if args.list or not args.name:
        if not args.list:
            raise ConfigError("uwbml run: name an experiment (uwbml run --list shows them)")
        for e in describe():
            print(f"{e['name']:24s} {e['description']}")
        return 0
    if not args.out:
        raise ConfigError(f"uwbml run {args.name}: --out DIR is required")
    path = run_experiment(args.name, args.out, config=args.config, quick=args.quick)
    print(json.dumps({"report": str(path), "experiment": args.name, "quick": bool(args.quick)}, indent=2))
    return 0


def _cmd_data(args) -> int:
    from .datasets.fetch import fetch, list_datasets

    if args.data_command == "list":
        rows = list_datasets()
        if args.json:
            print(json.dumps(rows, indent=2))
            return 0
        for r in rows:
            size = f"{r['size_bytes_known'] / 1e6:.1f} MB" + (f" + {r['size_note']}" if r["size_note"] else "")
            print(f"{r['name']:15s} {r['licence']:12s} {r['files']:4d} files, {size}\n"
                  f"  {r['holds']}\n  cite: {r['citation']}\n  {r['homepage']}")
        return 0
    rep = fetch(args.name, args.to, files=args.files, base_url=args.base_url, progress=not args.quiet)
    print(json.dumps(rep.as_dict(), indent=2))
    if rep.not_at_source:
        print(f"uwbml data fetch: {len(rep.not_at_source)} listed files are not at the source (see not_at_source)",
              file=sys.stderr)
    return 0


def _int_at_least(minimum: int, expected: str, rule: str):
    """An argparse type: an integer >= ``minimum``, else a usage error (exit 2) saying ``rule``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{rule} >= {minimum}, got {value}")
        return value

    return parse


#: ``--seed``: numpy's SeedSequence takes no negative entropy
_seed = _int_at_least(0, "a non-negative integer", "a seed must be")
#: a row count
_count = _int_at_least(1, "a positive integer", "must be")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="uwbml", description="UWB ranging: simulate, detect, correct, evaluate.")
    ap.add_argument("--data-root", help="root of measured datasets (default: $UWBML_DATA, ../shared/datasets beside a checkout, "
                    "then the cache of `uwbml data fetch`)")
    ap.add_argument("--debug", action="store_true", help="on a failure, show the Python traceback")
    ap.add_argument("--no-verify", action="store_true",
                    help="skip the SHA-256 check of each shard against its manifest (faster; page CRCs still checked)")
    ap.add_argument("--allow-implausible", action="store_true",
                    help="skip the plausibility checks on read data (unit mistakes: ranges vs true distances and "
                         "anchor geometry, powers vs the UWB emission limit; docs/reliability.md)")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="write a simulated measurement dataset (sharded parquet)")
    s.add_argument("config", help="simulation YAML, or the name of a packaged one (configs/experiments/: office_4anchor, ...)")
    s.add_argument("--out", required=True, help="output directory (resumable)")
    s.add_argument("--seed", type=_seed, default=None, help="override the config's seed")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                   help="run the shards on a dask cluster: 'local' (one worker per CPU), 'local:N', or a "
                        "scheduler address tcp://host:8786 (needs uwbml[dask]; same output; docs/scaling.md)")
    s.set_defaults(func=_cmd_simulate)

    d = sub.add_parser("demo", help="the main job on the embedded default: simulate every device and report")
    d.add_argument("--out", default="out/demo", help="report directory (default out/demo)")
    d.add_argument("--quick", action="store_true", help="few links (a smoke run; noisy statistics)")
    d.add_argument("--seed", type=_seed, default=0)
    d.add_argument("--quiet", action="store_true")
    d.add_argument("--workers", type=int, choices=(1, 2), default=None,
                   help="2: the closed-loop, P4 and cross-platform sections run on two worker processes (default where the "
                        "machine has 2 CPUs or more; the report is the same)")
    d.set_defaults(func=_cmd_demo)

    m = sub.add_parser("import", help="import a measured dataset into the data contract (parquet)")
    m.add_argument(
        "format",
        help="kolakowski2018 | hanyang2025 | hanyang2025_dynamic | ewine | ghent_idlab | cliansang | csv",
    )
    m.add_argument("src", nargs="?", default=None, help="dataset folder or CSV file (default: the data root's folder)")
    m.add_argument("--out", required=True, help="output directory")
    m.add_argument("--map", help="csv only: YAML column map onto the data contract")
    m.add_argument("--delimiter", help="csv only: field separator (default: the map's csv.delimiter, else ',')")
    m.add_argument("--decimal", choices=(".", ","), help="csv only: decimal mark (default: the map's csv.decimal, else '.')")
    m.add_argument("--quiet", action="store_true")
    m.set_defaults(func=_cmd_import)

    g = sub.add_parser("diagnose", help="find, trace and add the effects behind measured range errors")
    g.add_argument("data", help="contract parquet file or shard directory (measurements with ground truth)")
    g.add_argument("--out", required=True, help="report directory (report.json, report.md, figures/)")
    g.add_argument("--model", default=None,
                   help="starting model: a simulation/effects YAML whose effects predict each range "
                        "(default: geometry only, predicted = true distance); the updated model is OUT/model.yaml")
    g.add_argument("--max-steps", type=int, default=6, help="most effects added (default 6)")
    g.add_argument("--groups", default=None,
                   help="CV group column (default: sessions of static geometries, time blocks of sessions with a "
                        "moving tag, else tag geometry)")
    g.add_argument("--seed", type=_seed, default=0)
    g.add_argument("--no-cir", action="store_true",
                   help="skip the CIR-level comparison (run when the data has cir_re: measured vs simulated CIRs)")
    g.add_argument("--quick-cir", action="store_true", help="CIR level on a subsample with a shorter fit")
    g.set_defaults(func=_cmd_diagnose)

    lb = sub.add_parser("label", help="residual-based LOS/NLOS self-labelling (P4): adds label_nlos, label_source")
    lb.add_argument("data", help="contract parquet file or shard directory (epochs of >= D + 2 anchors)")
    lb.add_argument("--out", required=True, help="output shard directory (part-00000.parquet + manifest.json)")
    lb.add_argument("--h", type=float, default=0.04,
                   help="KDE bandwidth in metres (default 0.04, P4's value for 5-8 anchors; re-choose it with "
                        "uwbml.labeling.choose_bandwidth on a labelled development scene for another setup)")
    lb.add_argument("--dims", type=int, choices=(2, 3), default=None,
                   help="localise in 2-D or 3-D (default: 2-D when anchor heights are missing or all equal)")
    lb.set_defaults(func=_cmd_label)

    from .mitigation.calibration import CALIBRATION_KINDS

    c = sub.add_parser("calibrate", help="fit a range / antenna-delay / anchor calibration, or apply one",
                       description="uwbml calibrate KIND DATA --out DIR fits a calibration on contract rows and writes "
                                   "DIR/calibration.json; uwbml calibrate apply CALIBRATION.json DATA --out DIR writes the "
                                   "rows corrected (originals kept in uncalibrated_* columns).  Methods and their "
                                   "assumptions: docs/calibration_*.md.")
    c.add_argument("kind", choices=[*CALIBRATION_KINDS, "apply"])
    c.add_argument("data", nargs="+", help="DATA (contract parquet file or shard directory); for apply: CALIBRATION.json DATA")
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--config", default=None, help="options YAML (default: configs/calibration/<kind>.yaml)")
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one option (repeatable; YAML value)")
    c.set_defaults(func=_cmd_calibrate)

    t = sub.add_parser("train", help="train an NLOS classifier / range-error regressor into a model directory")
    t.add_argument("config", help="train YAML, or the name of a packaged one (configs/models/: dw1000-diag-gbt, dw1000-gbt, ...)")
    t.add_argument("--data", required=True, help="contract parquet file or shard directory (with CIRs and ground truth)")
    t.add_argument("--out", required=True, help="model directory (metadata.json + estimator files)")
    t.add_argument("--seed", type=_seed, default=None, help="override the config's seed")
    t.add_argument("--quiet", action="store_true", help="no progress lines")
    t.set_defaults(func=_cmd_train)

    ad = sub.add_parser("adapt", help="adapt a model directory to a new site's data (unlabelled, or few-shot with --labelled)")
    ad.add_argument("model_dir", help="directory written by uwbml train")
    ad.add_argument("--data", required=True, help="the target site's rows (contract parquet file or shard directory)")
    ad.add_argument("--out", required=True, help="the adapted model directory")
    ad.add_argument("--labelled", action="store_true",
                    help="few-shot: use the data's ground truth (true_distance_m / positions, los / condition)")
    ad.add_argument("--seed", type=_seed, default=0)
    ad.set_defaults(func=_cmd_adapt)

    x = sub.add_parser("export", help="export a model directory's estimators for on-device use")
    x.add_argument("model_dir", help="directory written by uwbml train")
    x.add_argument("--onnx", action="store_true", help="write ONNX graphs + an onnxruntime parity check")
    x.add_argument("--out", default=None, help="output directory (default MODEL_DIR/onnx)")
    x.add_argument("--data", default=None,
                   help="parity rows from this dataset's representation (default: draws within the training feature ranges)")
    x.add_argument("--rows", type=_count, default=1000, help="parity rows (default 1000)")
    x.set_defaults(func=_cmd_export)

    e = sub.add_parser("evaluate", help="cross-platform evaluation: train-device x test-device matrices, report")
    e.add_argument("config", help="experiment YAML (configs/experiments/cross_platform.yaml)")
    e.add_argument("--out", required=True, help="report directory (report.json, report.md, heatmaps)")
    e.add_argument("--quick", action="store_true", help="small smoke run (noisy numbers)")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=_cmd_evaluate)

    v = sub.add_parser("devices", help="list the device profiles")
    v.set_defaults(func=_cmd_devices)

    rn = sub.add_parser("run", help="run a registered experiment (uwbml run --list) into a report folder")
    rn.add_argument("name", nargs="?", help="experiment name (see --list)")
    rn.add_argument("--list", action="store_true", help="list the registered experiments")
    rn.add_argument("--config", default=None, help="YAML mapping of the experiment's settings (its Config)")
    rn.add_argument("--quick", action="store_true", help="the experiment's quick setting (seconds to minutes)")
    rn.add_argument("--out", default=None, help="report folder (report.json, report.md, figures/)")
    rn.set_defaults(func=_cmd_run)

    dt = sub.add_parser("data", help="public datasets by name: list them, fetch one (checksums, cache, resume)")
    dsub = dt.add_subparsers(dest="data_command", required=True)
    dl = dsub.add_parser("list", help="name, licence, size, citation and contents of every dataset")
    dl.add_argument("--json", action="store_true")
    df_ = dsub.add_parser("fetch", help="download a dataset (default into the per-user cache, the last data root)")
    df_.add_argument("name")
    df_.add_argument("--to", default=None, help="folder to put NAME/ in (default: the per-user cache)")
    df_.add_argument("--files", default=None, help="glob over the dataset's paths, e.g. 'results/*.csv'")
    df_.add_argument("--base-url", default=None, help="a mirror with the same layout")
    df_.add_argument("--quiet", action="store_true", help="no progress bar")
    dt.set_defaults(func=_cmd_data)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    global VERIFY_SHARDS, CHECK_PLAUSIBLE
    VERIFY_SHARDS = not args.no_verify
    CHECK_PLAUSIBLE = not args.allow_implausible
    if args.data_root:
        import os

        os.environ["UWBML_DATA"] = args.data_root
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"uwbml {args.command}: interrupted; shards already written are kept and a rerun with the "
              "same --out resumes after them", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `uwbml data list | head`: the reader left, nothing is wrong
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (UwbmlError, ValidationError) as exc:
        if args.debug:
            raise
        if isinstance(exc, ValidationError):  # a model validated outside validate_model
            from .config_files import format_validation_error

            exc = f"invalid {exc.title}: {format_validation_error(exc)}"
        msg = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())  # one line
        print(f"uwbml {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - one line for the user, the traceback with --debug
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else ""
        print(f"uwbml {args.command}: error: {type(exc).__name__}: {msg} (unexpected: rerun with --debug "
              "for the traceback and report it)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
