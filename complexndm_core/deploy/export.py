"""A trained run out of Python: the observer's two programs (``deploy.observer``) as files, verified.

``export_run`` writes, into one folder,

* ``start`` and ``update`` as ONNX (``start.onnx``, ``update.onnx``, translated from their jaxprs by
  ``deploy.onnx_graph``) or as
  StableHLO (``start.stablehlo``, ``update.stablehlo``: ``jax.export``'s serialisation, which
  ``jax.export.deserialize`` reads, and ``start.mlir``, ``update.mlir``: the StableHLO modules as text
  for other compilers), each self-contained, the run's parameters and normalisation inside;
* ``model.json`` (written last: a folder with it holds a whole export): the inputs and outputs with
  their names, shapes and units, the sample period, the state size, the parameter count, the FLOPs
  of one update, the verification (``deploy.verify``) and the latency of one update.

``load_export`` gives an :class:`~complexndm_core.deploy.observer.Observer` that runs the files
(in onnxruntime, or in ``jax.export.deserialize``): what the verification and the Deploy page run.
"""
from __future__ import annotations

import json
import time
from importlib import metadata
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.common import files
from complexndm_core.data.frames import INPUT_COLS, TARGET_COLS, to_celsius
from complexndm_core.deploy import onnx_graph, verify
from complexndm_core.deploy.observer import Observer, ObserverError, ObserverSpec, observer_model, observer_programs, \
    program_shapes
from complexndm_core.deploy.replay import recording
from complexndm_core.model.network import count_params
from complexndm_core.readouts.diagnostics import estimate_profile
from complexndm_core.readouts.experiment import cached_frame, load_run
from complexndm_core.readouts.whatif import UNITS
from complexndm_core.runs.folder import Run, data_cache_dir

# Imports inside functions: onnx and onnxruntime come with the ``export`` extra, which the rest of the
# library does without (:func:`need_extra` names it); so does flatbuffers, which ``jax.export`` needs
# to serialize a StableHLO program.

FORMATS = ("onnx", "stablehlo")
MODEL_FILE = "model.json"
EXTRA = "export"
ONNX_OPSET = 17                    # onnxruntime 1.13 (2022) and later run it
PACKAGES = {"onnx": ("onnx", "onnxruntime"), "stablehlo": ("flatbuffers",)}
NAMES = {"start": (("y_past",), ("state",)), "update": (("state", "features"), ("new_state", "temperatures"))}


class ExportError(ValueError):
    """A run or an export folder that cannot be exported or read; one sentence naming the cause."""


def need_extra(fmt: str) -> None:
    """``ExportError`` in one line naming the extra to install when ``fmt`` needs packages that are missing."""
    if fmt not in FORMATS:
        raise ExportError(f"The format must be one of {', '.join(FORMATS)} (got {fmt!r}).")
    missing = [name for name in PACKAGES[fmt] if not _installed(name)]
    if missing:
        label = "An ONNX" if fmt == "onnx" else "A StableHLO"
        raise ExportError(f"{label} export needs {', '.join(missing)}: pip install 'complexndm-explorer[{EXTRA}]' "
                          f"(make install does it).")


def _installed(name: str) -> bool:
    try:
        metadata.version(name)
    except metadata.PackageNotFoundError:
        return False
    return True


def program_files(fmt: str) -> dict[str, str]:
    """``{"start": file, "update": file}`` of a format."""
    ext = "onnx" if fmt == "onnx" else "stablehlo"
    return {name: f"{name}.{ext}" for name in NAMES}


def _stablehlo(fn: Callable, shapes: tuple) -> tuple[bytes, str]:
    exported = jax.export.export(jax.jit(fn))(*[jax.ShapeDtypeStruct(s, jnp.float32) for s in shapes])
    return bytes(exported.serialize()), exported.mlir_module()


def write_programs(model, fmt: str, out: Path) -> dict[str, int]:
    """Write the two programs of ``model`` (an ``ObserverModel``) as ``fmt`` into ``out``; ``{file: bytes}``."""
    sizes = {}
    for (name, fn), shapes in zip(zip(NAMES, observer_programs(model)), program_shapes(model.spec)):
        path = out / program_files(fmt)[name]
        if fmt == "onnx":
            data = onnx_graph.to_onnx(fn, shapes, *NAMES[name], name=f"complexndm_{name}", opset=ONNX_OPSET)
        else:
            data, text = _stablehlo(fn, shapes)
            files.atomic_write_bytes(path.with_suffix(".mlir"), text.encode())
        files.atomic_write_bytes(path, data)
        sizes[path.name] = len(data)
    return sizes


def load_export(folder) -> tuple[Observer, dict]:
    """The observer that runs an export's files, and its ``model.json``; ``ExportError`` names what is wrong."""
    info = read_model_json(folder)
    return program_observer(Path(folder), info["format"], ObserverSpec.from_dict(info["observer"])), info


def program_observer(folder: Path, fmt: str, spec: ObserverSpec) -> Observer:
    """An observer on the program files of ``fmt`` in ``folder`` (onnxruntime, or ``jax.export.deserialize``)."""
    paths = {name: folder / f for name, f in program_files(fmt).items()}
    absent = [str(p) for p in paths.values() if not p.is_file()]
    if absent:
        raise ExportError(f"The export in {folder} lacks {', '.join(absent)}.")
    if fmt == "onnx":
        need_extra(fmt)
        programs = [_ort_program(paths[name], name) for name in NAMES]
    else:
        programs = [_stablehlo_program(paths[name]) for name in NAMES]
    return Observer(spec, *programs)


def read_model_json(folder) -> dict:
    """An export folder's ``model.json``, checked for what :func:`load_export` reads."""
    path = Path(folder) / MODEL_FILE
    if not path.is_file():
        raise ExportError(f"{folder} holds no export: it has no {MODEL_FILE}.")
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ExportError(f"{path} cannot be read ({e}).") from None
    if not isinstance(info, dict) or info.get("format") not in FORMATS or not isinstance(info.get("files"), dict) \
            or set(info["files"]) != set(NAMES) or not isinstance(info.get("observer"), dict):
        raise ExportError(f"{path} is not a complexNDM export's description.")
    try:
        ObserverSpec.from_dict(info["observer"])
    except (ObserverError, TypeError) as e:
        raise ExportError(f"{path}: {e}") from None
    return info


def _ort_program(path: Path, name: str) -> Callable:
    import onnxruntime as ort    # the export extra (module note)

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1   # one small update: threads only cost
    try:
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as e:   # onnxruntime raises its own exception types for a bad file
        raise ExportError(f"onnxruntime cannot load {path} ({type(e).__name__}).") from None
    inputs, _ = NAMES[name]
    if len(inputs) == 1:
        return lambda a: session.run(None, {inputs[0]: a})[0]
    return lambda a, b: tuple(session.run(None, {inputs[0]: a, inputs[1]: b}))


def _stablehlo_program(path: Path) -> Callable:
    try:
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception as e:   # a foreign or truncated file: jax raises what its decoder meets
        raise ExportError(f"jax.export cannot read {path} ({type(e).__name__}).") from None
    call = jax.jit(exported.call)
    return lambda *args: jax.tree_util.tree_map(np.asarray, call(*args))


def describe(spec: ObserverSpec, fmt: str) -> dict:
    """The inputs and outputs of both programs, named, with shapes and units (``model.json``'s)."""
    state = {"name": "state", "shape": [spec.state_size], "dtype": "float32",
             "about": f"Re x of the {spec.n_kept} kept hidden states, their Im x, then the start's read-out offset "
                      f"(4, normalised); opaque to a caller: start makes it, update carries it on"}
    features = {"name": "features", "shape": [len(INPUT_COLS)], "dtype": "float32", "columns": list(INPUT_COLS),
                "units": [UNITS[c] for c in INPUT_COLS],
                "about": f"means over {spec.downsample} raw samples ({spec.step_s:g} s) of each input; i_s = "
                         f"sqrt(i_d^2 + i_q^2) and u_s = sqrt(u_d^2 + u_q^2) of each raw sample before the mean"}
    temps = {"dtype": "float32", "columns": list(TARGET_COLS), "units": [UNITS[c] for c in TARGET_COLS]}
    return {
        "start": {"inputs": [{"name": "y_past", "shape": [spec.prediction_length, len(TARGET_COLS)], **temps,
                              "about": f"the measured temperatures of the last {spec.prediction_length} model "
                                       "steps (block means), oldest first"}],
                  "outputs": [state]},
        "update": {"inputs": [state, features],
                   "outputs": [{**state, "name": "new_state"},
                               {"name": "temperatures", "shape": [len(TARGET_COLS)], **temps,
                                "about": "the estimate at the end of this model step"}]},
    }


def windowed_celsius(loaded, profile_id: int) -> np.ndarray:
    """The windowed model's estimate of a whole profile, ``(T, 4)`` °C: the Predictions page's."""
    u, y = loaded.profile(profile_id)
    est = estimate_profile(loaded.params, loaded.config, u, y)
    return np.asarray(to_celsius(np.asarray(est.y_hat, np.float64), loaded.scales))


def _versions(fmt: str) -> dict:
    names = ("jax", "jaxlib") + PACKAGES[fmt]
    return {n: metadata.version(n) for n in names if _installed(n)}


def export_run(run_dir, fmt: str, out, which: str = "best", progress: Callable[[str], None] | None = None,
               latency_calls: int = verify.LATENCY_CALLS) -> dict:
    """Export a run's ``which`` parameters as ``fmt`` into ``out``, verify the files over the run's test
    profiles and time one update; returns ``model.json``'s content (written last).

    ``ExportError`` (or the run's ``CheckpointError``/``DataError``) for a run it cannot export;
    ``verify.VerificationError`` after writing everything when the files differ from the JAX observer
    by more than ``verify.TOLERANCE_K`` (``model.json`` then says so too).
    """
    say = progress or (lambda text: None)
    t0 = time.perf_counter()
    need_extra(fmt)
    run = Run(run_dir)
    if not run.exists():
        raise ExportError(f"{run_dir} is not a run folder: it has no config.json.")
    info = run.data_info()
    loaded = load_run(run, which, cached_frame(info, data_cache_dir()))
    model = observer_model(loaded.params, loaded.config, loaded.scales)
    if model.spec.n_kept == 0:
        raise ExportError(f"Every mode of {run.path.name} is removed: its estimate is a constant, with no state to run.")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say(f"writing {fmt} programs ({model.spec.n_kept} of {model.spec.n_states} states kept)")
    sizes = write_programs(model, fmt, out)
    exported, reference = program_observer(out, fmt, model.spec), Observer.from_model(model)
    recs = [recording(loaded.frame, pid) for pid in loaded.config.test_profiles]
    check = verify.verify(exported, reference, recs, lambda pid: windowed_celsius(loaded, pid), progress=say)
    say("timing one update")
    timing = verify.latencies({fmt_runtime(fmt): exported, "jax": reference}, latency_calls)
    median = timing[fmt_runtime(fmt)]["median_us"]
    result = {
        "format": fmt, "files": program_files(fmt), "bytes": sizes, "run": str(run.path.resolve()),
        "checkpoint": which, "edits": list(loaded.config.edits), "observer": model.spec.to_dict(),
        "sample_period_s": model.spec.sample_period_s, "model_step_s": model.spec.step_s,
        "downsample": model.spec.downsample, "state_size": model.spec.state_size,
        "programs": describe(model.spec, fmt),
        "parameters": {"run": count_params(loaded.params), "exported": verify.constant_count(model)},
        **verify.update_cost(model), "verification": check, "latency": timing,
        "realtime_factor": model.spec.step_s / (median * 1e-6), "versions": _versions(fmt),
    }
    result["export_s"] = time.perf_counter() - t0
    files.write_json(out / MODEL_FILE, result)
    if not check["passed"]:
        raise verify.VerificationError(verify.failure_sentence(check, program_files(fmt)["update"]))
    return result


def fmt_runtime(fmt: str) -> str:
    """The runtime an export's files run in: ``onnxruntime`` or ``stablehlo`` (``jax.export.deserialize``)."""
    return "onnxruntime" if fmt == "onnx" else "stablehlo"
