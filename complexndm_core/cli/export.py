"""``complexndm export``: a run's streaming observer as ONNX or StableHLO files, verified against the
JAX observer over the run's test profiles, with the cost of one update (``complexndm_core.deploy``)."""
from __future__ import annotations

import sys

from complexndm_core.cli.signals import Signals

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.

FORMATS = ("onnx", "stablehlo")          # as deploy.export.FORMATS (kept here: no JAX at load time)


def add_parsers(sub) -> None:
    """The ``export`` subcommand."""
    e = sub.add_parser("export", help="a run's observer as ONNX or StableHLO files, verified, with its cost",
                       description="Write the run's streaming observer (start: P measured temperatures -> state; "
                                   "update: state and one model step's inputs -> state and four temperatures, "
                                   "°C) as two self-contained files and a model.json, replay the run's test "
                                   "profiles through the files sample by sample against the JAX observer "
                                   "(exit 1 above 1e-3 K), and time one update. ONNX needs the export extra.")
    e.add_argument("run", help="run folder")
    e.add_argument("--format", choices=FORMATS, required=True, help="onnx (onnxruntime, C++, ...) or stablehlo "
                                                                    "(jax.export and other StableHLO compilers)")
    e.add_argument("--out", required=True, metavar="DIR", help="folder for the files (an earlier export there "
                                                                 "is replaced)")
    e.add_argument("--which", choices=["best", "last", "init"], default="best",
                   help="parameters to export (default: best)")
    e.set_defaults(func=cmd_export)


def cmd_export(args, signals: Signals) -> int:
    from complexndm_core.deploy.export import export_run, fmt_runtime

    result = export_run(args.run, args.format, args.out, which=args.which,
                        progress=lambda text: print(f"{text} ...", file=sys.stderr, flush=True))
    for line in summary_lines(result, fmt_runtime(args.format)):
        print(line)
    print(f"wrote {args.out}")
    return 0


def summary_lines(r: dict, runtime: str) -> list[str]:
    """What ``complexndm export`` prints about a finished export (``model.json``'s content)."""
    spec, check, lat = r["observer"], r["verification"], r["latency"]
    steps = sum(p["steps"] for p in check["profiles"])
    profiles = ", ".join(str(p["profile"]) for p in check["profiles"])
    return [
        f"files: " + ", ".join(f"{name} {size / 1024:.1f} KiB" for name, size in r["bytes"].items()) + ", model.json",
        f"state: {spec['state_size']} float32 ({spec['n_kept']} of {spec['n_states']} hidden states, then the start "
        f"offset); {r['parameters']['run']:,} parameters; {r['flops_per_update']:,} FLOPs an update",
        f"verified on test profiles {profiles} ({steps:,} model steps, sample by sample): largest difference "
        f"from the JAX observer {check['max_diff_K']:.2g} K (profile {check['profile']}, step {check['step']}; "
        f"at most {check['tolerance_K']:g} K); the JAX observer from the windowed model "
        f"{check['windowed_max_diff_K']:.2g} K",
        f"one update: {runtime} median {lat[runtime]['median_us']:.0f} µs (p99 {lat[runtime]['p99_us']:.0f} µs), "
        f"JAX jitted median {lat['jax']['median_us']:.0f} µs (p99 {lat['jax']['p99_us']:.0f} µs): "
        f"{r['realtime_factor']:,.0f} times faster than the {r['model_step_s']:g} s model step",
        f"done in {r['export_s']:.1f} s",
    ]
