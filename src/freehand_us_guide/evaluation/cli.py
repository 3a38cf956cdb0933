"""evaluate: complete simulated sessions per phantom × strategy × voxel size × seed, scored
against ground truth, with a table, plots and every run in JSON.

Runs go one at a time through guide.launch (headless), each against its own ROS master. The
records accumulate in OUT/runs.json: running again with the same --out skips the runs that
succeeded before (--rerun repeats them), so a matrix can be filled in several sittings. --also
adds the runs of other --out folders (sittings side by side) to the report without writing to
those folders.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import yaml

from ..strategies import STRATEGIES

BUILT_IN_PHANTOMS = ("thesis", "ribs", "oblique", "twodepth")
QUICK = {"phantoms": ["thesis"], "strategies": ["guided", "raster", "initial_only"], "voxel_sizes": [0.005],
         "seeds": [1]}


def resolve_phantom(name_or_path: str, config_dir: pathlib.Path) -> tuple[str, str]:
    """(name, absolute YAML path) of a built-in phantom name or a phantom YAML file."""
    path = pathlib.Path(name_or_path)
    if not path.suffix:
        path = config_dir / f"phantom_{name_or_path}.yaml"
    if not path.is_file():
        raise ValueError(f"phantom {name_or_path!r}: no such file {path} "
                         f"(built-in names: {', '.join(BUILT_IN_PHANTOMS)})")
    spec = yaml.safe_load(path.read_text()) or {}
    from ..simulation.phantom import Phantom

    Phantom.from_dict(spec)        # a broken phantom fails here, before any session starts
    return str(spec.get("name") or path.stem), str(path.resolve())


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--phantoms", nargs="+", default=list(BUILT_IN_PHANTOMS),
                        help="built-in names or phantom YAML files (default: %(default)s)")
    parser.add_argument("--strategies", nargs="+", default=list(STRATEGIES), choices=STRATEGIES,
                        help="(default: all)")
    parser.add_argument("--voxel-sizes", nargs="+", type=float, default=[0.001, 0.002, 0.005],
                        help="voxel edge lengths in m (default: %(default)s)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5],
                        help="operator noise seeds (default: %(default)s)")
    parser.add_argument("--quick", action="store_true",
                        help="thesis phantom; guided, raster, initial_only; 5 mm; seed 1 (overrides the four above)")
    parser.add_argument("--out", default=os.path.join("results", "evaluation"),
                        help="folder for runs.json, the runs and the report (default: %(default)s)")
    parser.add_argument("--timeout", type=float, default=900.0, help="s of wall time per session (default 900)")
    parser.add_argument("--simulation-config", help="renderer + operator YAML "
                        "(default: the package's config/simulation_evaluation.yaml)")
    parser.add_argument("--guide-config", help="calculation_node YAML (default: the package's config/guide.yaml)")
    parser.add_argument("--cache-dir", help="ground-truth cache (default: ~/.cache/freehand_us_guide/reachable)")
    parser.add_argument("--docs", help="also write the report into this Markdown file (between its "
                        "results markers) and the plots into the folder of the same name")
    parser.add_argument("--rerun", action="store_true", help="repeat runs that succeeded before")
    parser.add_argument("--report-only", action="store_true", help="no sessions: rebuild the report from runs.json")
    parser.add_argument("--rescore", action="store_true",
                        help="with --report-only: score the successful runs again from their folders first")
    parser.add_argument("--predictions", action="store_true",
                        help="no sessions, no report: per --out and --also folder, how much of what the planner "
                             "predicted each guided path would reveal it did (from the runs' saved maps)")
    parser.add_argument("--also", nargs="+", default=[], metavar="DIR",
                        help="more --out folders whose runs.json the report merges in (read only; a run in "
                        "several: the successful one, then the one finished last)")
    return parser


def _save(path: pathlib.Path, records: dict) -> None:
    partial = path.with_suffix(".json.tmp")
    partial.write_text(json.dumps(records, indent=1))
    os.replace(partial, path)


def merge(*sittings: dict) -> dict:
    """Records of several runs.json by key: a successful run over a failed one, then the one
    finished last (the ISO timestamps sort in time)."""
    merged: dict = {}
    for records in sittings:
        for key, record in records.items():
            earlier = merged.get(key)
            rank = (record["status"] == "ok", record.get("finished_at") or "")
            if earlier is None or rank > (earlier["status"] == "ok", earlier.get("finished_at") or ""):
                merged[key] = record
    return merged


def _rescore(records: dict, args) -> None:
    """Metrics of every successful run again from its folder (after a change of the metrics)."""
    from . import runner

    package = runner.package_dir()
    gone = []
    for record in records.values():
        if record["status"] != "ok":
            continue
        if not (pathlib.Path(record["run_dir"]) / "summary.json").exists():
            gone.append(record["key"])
            continue
        spec = runner.RunSpec(record["phantom"], record["phantom_path"], record["strategy"], record["voxel_size"],
                              record["seed"])
        config = runner.RunnerConfig(
            simulation_config=record.get("simulation_config") or str(package / "config/simulation_evaluation.yaml"),
            guide_config=record.get("guide_config") or str(package / "config/guide.yaml"),
            probe_config=str(package / "config/probe.yaml"), cache_dir=args.cache_dir)
        try:
            record["metrics"] = runner.score_run(spec, pathlib.Path(record["run_dir"]), config)
        except (OSError, ValueError, KeyError) as error:
            print(f"evaluate: {record['key']}: not rescored ({type(error).__name__}: {error})", file=sys.stderr)
    if gone:
        print(f"evaluate: {len(gone)} runs not rescored, their folders are gone (kept as scored before; "
              f"e.g. {gone[0]})", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.quick:
        args.phantoms, args.strategies = QUICK["phantoms"], QUICK["strategies"]
        args.voxel_sizes, args.seeds = QUICK["voxel_sizes"], QUICK["seeds"]
    out = pathlib.Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / "runs.json"
    records: dict = json.loads(runs_path.read_text()) if runs_path.exists() else {}
    if args.predictions:
        return _print_predictions([out, *map(pathlib.Path, args.also)])
    if not args.report_only:
        from . import runner

        package = runner.package_dir()
        try:
            phantoms = [resolve_phantom(p, package / "config") for p in args.phantoms]
            for size in args.voxel_sizes:
                if not 2e-4 <= size <= 0.05:
                    raise ValueError(f"--voxel-sizes {size} must be in [2e-4, 0.05] m")
        except (ValueError, OSError, KeyError) as error:
            print(f"evaluate: {error}", file=sys.stderr)
            return 2
        config = runner.RunnerConfig(
            simulation_config=str(pathlib.Path(args.simulation_config or package / "config/simulation_evaluation.yaml")
                                  .resolve()),
            guide_config=str(pathlib.Path(args.guide_config or package / "config/guide.yaml").resolve()),
            probe_config=str(package / "config/probe.yaml"), timeout=args.timeout, cache_dir=args.cache_dir)
        specs = [runner.RunSpec(name, path, strategy, size, seed)
                 for name, path in phantoms for size in args.voxel_sizes for seed in args.seeds
                 for strategy in args.strategies]
        started = time.monotonic()
        for index, spec in enumerate(specs, 1):
            earlier = records.get(spec.key)
            if earlier and earlier["status"] == "ok" and not args.rerun:
                print(f"evaluate: [{index}/{len(specs)}] {spec.key}: done before, skipped", flush=True)
                continue
            print(f"evaluate: [{index}/{len(specs)}] {spec.key} ...", flush=True)
            record = runner.run(spec, out, config)
            failures = (earlier or {}).get("previous_failures", [])
            if earlier and earlier["status"] != "ok":
                failures = failures + [earlier["reason"]]
            record["previous_failures"] = failures
            records[spec.key] = record
            _save(runs_path, records)
            m = record["metrics"] or {}
            outcome = (f"coverage of reachable {100 * m['coverage_reachable']:.1f} %, actions {m['actions']}"
                       if record["status"] == "ok" else f"FAILED: {record['reason']}")
            print(f"evaluate: [{index}/{len(specs)}] {spec.key}: {outcome} "
                  f"({record['wall_time'] or 0:.0f} s; {time.monotonic() - started:.0f} s so far)", flush=True)
    also = []
    for folder in args.also:
        path = pathlib.Path(folder).resolve() / "runs.json"
        if not path.exists():
            print(f"evaluate: --also {folder}: no {path}", file=sys.stderr)
            return 2
        also.append(json.loads(path.read_text()))
    if not records and not any(also):
        print(f"evaluate: no runs in {runs_path}", file=sys.stderr)
        return 1
    if args.report_only and args.rescore:
        for sitting in [records] + also:
            _rescore(sitting, args)
        _save(runs_path, records)          # the --also folders stay as they are: their sessions may still run
    merged = list(merge(records, *also).values())
    from . import report

    written = report.write_report(merged, out / "report.md", out / "plots", write_runs=True)
    print(f"evaluate: report {written}")
    if args.docs:
        docs = pathlib.Path(args.docs)
        written = report.write_report(merged, docs, docs.with_suffix(""), write_runs=True, into_markers=True)
        print(f"evaluate: report written into {written}")
    failed = sum(r["status"] != "ok" for r in merged)
    print(f"evaluate: {len(merged) - failed} runs ok, {failed} failed; every run of the report in "
          f"{out / 'plots' / 'runs.json'}")
    return 0


def _print_predictions(folders: list[pathlib.Path]) -> int:
    """Predicted against revealed voxels per path kind, for each folder's runs (evaluation.prediction)."""
    from ..planner import Planner
    from ..probe import ProbeSetup
    from ..ros.params import calculation_config
    from . import prediction, runner

    probe = ProbeSetup.from_mapping(yaml.safe_load((runner.package_dir() / "config/probe.yaml").read_text()))
    for folder in folders:
        path = folder.resolve() / "runs.json"
        if not path.exists():
            print(f"evaluate: --predictions: no {path}", file=sys.stderr)
            return 2
        rows = []
        for record in json.loads(path.read_text()).values():
            run_dir = pathlib.Path(record["run_dir"])
            if record["status"] != "ok" or not (run_dir / "maps").is_dir():
                continue
            node = calculation_config(yaml.safe_load((run_dir / "guide.yaml").read_text()) or {})
            rows += prediction.run_predictions(run_dir, Planner(probe.image, node.planner))
        for kind, row in prediction.summarize(rows).items():
            print(f"{folder}: {kind}: {row['paths']} paths, {row['predicted']} voxels predicted "
                  f"({row['predicted_priority']} priority), {row['new']} revealed ({row['new_per_predicted']:.2f} "
                  f"of the predicted count); of the predicted revealed: {row['hit_share']:.2f} "
                  f"(priority {row['priority_hit_share']:.2f}, others {row['other_hit_share']:.2f})")
    return 0
