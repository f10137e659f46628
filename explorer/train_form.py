"""The Train page's form: one widget per ``Config`` field (help from ``config.field_help()``, read
once), the presets (``complexndm_core.training.presets``), the data-source widgets, and what the
form's values will do: the plan, the expected duration, or the setting that is not valid. Widget
values live in session state under ``cfg_<field>``."""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import streamlit as st

from complexndm_core.data.frames import DataError, validate_csv_header
from complexndm_core.model.config import LOSS_WEIGHTS, NOT_TRAINING, START_MODES, Config, field_help
from complexndm_core.model.recurrence import MODES, resolve_mode
from complexndm_core.readouts.experiment import data_info_for
from complexndm_core.training import recipe
from complexndm_core.training.estimate import Estimate, estimate
from complexndm_core.training.presets import DEFAULT_TRAIN_PRESET, TRAIN_PRESETS
from explorer import bench_jobs, compute, jobs, runs_ui, state

HELP = field_help()               # read once, at import: never beside a thread that compiles
PRESETS = {p.label: name for name, p in TRAIN_PRESETS.items()}     # the selector's labels -> preset names
DEFAULT_PRESET = TRAIN_PRESETS[DEFAULT_TRAIN_PRESET].label
PRESET_KEY = "train_preset"
CUSTOM = "Custom"                 # the preset label when the fields match no preset
SOURCE_KEY = "train_source"
SOURCES = ("Built-in bench", "CSV path", "Upload a CSV")
BENCH_KEYS = {"bench_seed": "train_bench_seed", "bench_hours": "train_bench_hours"}
PATH_KEY = "train_csv_path"
UPLOAD_KEY = "train_upload"

# Sections of the form, in Config's order; a field missing here lands in "Other" (so none is lost).
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Structure (Table IV)", ("n_state", "prediction_length", "estimation_length", "hidden_size", "hidden_layers",
                              "n_inputs", "n_targets", "exact_start", "steady_fu", "f0_linear")),
    ("Eigenvalue prior (III-B/C)", ("r_min", "r_max", "max_phase", "scale_fu_init")),
    ("Loss (III-D)", ("smooth_q", "loss_weights")),
    ("Optimisation (IV-C)", ("batch_size", "epochs", "init_lr", "peak_lr", "end_lr", "warmup_frac", "weight_decay",
                             "eigen_lr_scale", "short_epochs", "short_length")),
    ("Data (IV-B)", ("num_samples", "downsample", "sample_period_s", "val_profiles", "test_profiles")),
    ("Run", ("seed", "mode", "snapshot_every")),
)
FIXED = {"n_inputs": "fixed by the data: 10 inputs per step", "n_targets": "fixed by the data: 4 temperatures"}
LR_FIELDS = ("init_lr", "peak_lr", "end_lr", "weight_decay")
PROFILE_FIELDS = ("val_profiles", "test_profiles")
# The form's labels: words with units (the config name leads the help).
LABELS = {
    "n_state": "Hidden states", "prediction_length": "Past samples fed to f0 (steps)",
    "estimation_length": "Window length L (steps)", "hidden_size": "Neurons per hidden layer",
    "hidden_layers": "Hidden layers", "n_inputs": "Inputs per step", "n_targets": "Temperatures estimated",
    "r_min": "Ring inner radius |λ| min", "r_max": "Ring outer radius |λ| max", "max_phase": "Phase bound Φ (× π)",
    "scale_fu_init": "Scale fu's start per state", "smooth_q": "Smoothness weight Q",
    "batch_size": "Batch size (windows)", "epochs": "Epochs", "init_lr": "Start learning rate",
    "peak_lr": "Peak learning rate", "end_lr": "End learning rate", "warmup_frac": "Warm-up (fraction of steps)",
    "weight_decay": "Weight decay", "eigen_lr_scale": "Eigenvalue learning-rate factor",
    "short_epochs": "Short-window epochs first", "short_length": "Short window length (steps)",
    "num_samples": "Training windows (0 = all)", "downsample": "Downsampling factor",
    "sample_period_s": "Raw sample period (s)", "val_profiles": "Validation profiles (ids)",
    "test_profiles": "Test profiles (ids)", "seed": "Seed", "mode": "Recurrence mode",
    "snapshot_every": "Eigenvalue snapshot every (steps)",
    "exact_start": "Exact start (not in the paper)", "steady_fu": "fu sets each mode's steady state (not in the paper)",
    "f0_linear": "f0 with a linear path from the past (not in the paper)", "loss_weights": "Per-target loss weights (not in the paper)",
}
CHOICES = {"exact_start": START_MODES, "loss_weights": LOSS_WEIGHTS}   # string fields shown as a choice
MODE_TEXT = {"auto": "auto (the fastest mode on this device)", "parallel": "parallel (associative scan)",
             "serial": "serial (lax.scan)", "fused": "fused (encoder, scan, read-out and losses in one scan)"}


def form_names() -> list[str]:
    """The Config fields the form shows: every training setting (not those model surgery sets)."""
    return [f.name for f in dataclasses.fields(Config) if f.name not in NOT_TRAINING]


def key(name: str) -> str:
    return f"cfg_{name}"


def groups() -> list[tuple[str, list[str]]]:
    names = form_names()
    listed = [n for _, g in GROUPS for n in g]
    out = [(title, [n for n in g if n in names]) for title, g in GROUPS]
    other = [n for n in names if n not in listed]
    return out + ([("Other", other)] if other else [])


def to_widget(name: str, value: Any) -> Any:
    """A Config value as its widget shows it (max_phase in units of pi, profile lists as text)."""
    if name == "max_phase":
        return round(float(value) / math.pi, 6)
    if name in PROFILE_FIELDS:
        return ", ".join(str(int(p)) for p in value)
    return value


def from_widget(name: str, value: Any) -> Any:
    if name == "max_phase":
        return float(value) * math.pi
    if name in PROFILE_FIELDS:
        parts = [p.strip() for p in str(value).replace(";", ",").split(",") if p.strip()]
        try:
            return tuple(int(p) for p in parts)
        except ValueError:
            raise ValueError(f"{name} must be comma-separated integer profile ids (got {value!r})") from None
    return value


def preset_values(label: str) -> dict[str, Any]:
    """The widget values of the preset labelled ``label``: its config (a learn preset's planned by the
    recipe on the windows its bench gives, ``Preset.plan``) and its bench settings."""
    preset = TRAIN_PRESETS[PRESETS[label]]
    info = data_info_for("synthetic", preset.bench_seed, preset.bench_hours)
    base = Config().replace(**preset.fields)
    windows = compute.train_window_count(compute.info_key(info), json.dumps(base.to_dict(), sort_keys=True))
    cfg = preset.plan(windows).config
    values = {key(n): to_widget(n, getattr(cfg, n)) for n in form_names()}
    values.update({BENCH_KEYS["bench_seed"]: preset.bench_seed, BENCH_KEYS["bench_hours"]: preset.bench_hours})
    return values


def presets_text() -> str:
    """Every preset in one line, from its own description (``Preset.describe``)."""
    return "Presets: " + "; ".join(f"**{p.label}**, {p.describe()}" for p in TRAIN_PRESETS.values()) + "."


def show_config(config: Config, data: dict | None = None) -> None:
    """Put ``config`` (a running run's) and its bench (``data``, its data record) into the form's
    fields, before they are drawn."""
    state.apply({key(n): to_widget(n, getattr(config, n)) for n in form_names()})
    if data and data.get("source") == "synthetic":
        state.apply({BENCH_KEYS[k]: data[k] for k in BENCH_KEYS if k in data})
        st.session_state[SOURCE_KEY] = SOURCES[0]


def set_defaults() -> None:
    state.set_defaults({PRESET_KEY: DEFAULT_PRESET, SOURCE_KEY: SOURCES[0], PATH_KEY: "",
                        **preset_values(DEFAULT_PRESET)})


def matching_preset() -> str:
    """The preset whose values every field holds now, or ``CUSTOM``: what the preset label shows."""
    ss = st.session_state
    for name in PRESETS:
        if all(ss.get(k) == v for k, v in preset_values(name).items()):
            return name
    return CUSTOM


def sync_preset() -> None:
    """Make the preset label match the fields (call before the selector is drawn): after an edit, or
    after leaving the page and coming back, it reads the matching preset or ``CUSTOM``."""
    st.session_state[PRESET_KEY] = matching_preset()


def on_preset() -> None:
    name = st.session_state[PRESET_KEY]
    if name in PRESETS:
        state.apply(preset_values(name))


def late_preset() -> str | None:
    """On a Start press (call before the selector and the fields are drawn): the preset the selector
    names when the fields still hold another preset's values, after putting that preset's values
    into the fields; ``None`` otherwise. A form sends the values it showed, so a Start pressed before
    the form took a newly chosen preset would train the previous preset's settings."""
    named = st.session_state.get(PRESET_KEY)
    if named not in PRESETS or matching_preset() in (named, CUSTOM):
        return None
    state.apply(preset_values(named))
    return named


def field_widget(name: str, default: Any, disabled: bool) -> None:
    """The widget of one field. Numbers have no bounds of their own: ``Config`` checks every value and
    :func:`check_form` names the field that is not valid (a bound in the browser would refuse the
    value and say nothing)."""
    k = key(name)
    help_text = f"`{name}`: {HELP.get(name, '')}"
    label = LABELS.get(name, name)
    common = {"key": k, "help": help_text, "disabled": disabled or name in FIXED, "persist_state": "session"}
    if name in FIXED:
        common["help"] = f"{help_text} ({FIXED[name]})"
    if name == "mode":
        st.selectbox(label, MODES, format_func=lambda m: MODE_TEXT.get(m, m), **common)
    elif name in CHOICES:
        st.selectbox(label, CHOICES[name], **common)
    elif name in PROFILE_FIELDS:
        st.text_input(label, **common)
    elif name == "max_phase":
        st.number_input(label, step=0.05, format="%.4f", **common)
    elif name in LR_FIELDS:
        st.number_input(label, step=1e-5, format="%.2e", **common)
    elif isinstance(default, bool):
        st.toggle(label, **common)
    elif isinstance(default, int):
        st.number_input(label, step=2 if name == "n_state" else 1, **common)
    elif isinstance(default, float):
        st.number_input(label, step=0.05 if default < 10 else 1.0, format="%.4g", **common)
    else:
        st.text_input(label, **common)


def form_fields(disabled: bool) -> None:
    """Every Config field, by section, three per row."""
    defaults = Config()
    for title, names in groups():
        with st.expander(title, expanded=title.startswith(("Structure", "Optimisation"))):
            cols = st.columns(3)
            for i, name in enumerate(names):
                with cols[i % 3]:
                    field_widget(name, getattr(defaults, name), disabled)


def config_from_state() -> Config:
    """The Config the form describes; ``ValueError`` naming the field when a value is invalid."""
    values = {}
    for name in form_names():
        v = from_widget(name, st.session_state[key(name)])
        if isinstance(getattr(Config(), name), int) and not isinstance(v, bool) and isinstance(v, float):
            if v != int(v):
                raise ValueError(f"{name} must be an integer (got {v!r})")
            v = int(v)
        values[name] = v
    return Config(**values)


def setting_message(err: ValueError) -> str:
    """``Config``'s message with its leading field names as the form labels them: ``batch_size must
    be ...`` -> ``Invalid setting: Batch size (windows), `batch_size`, must be ...``."""
    text = str(err)
    names, _, rest = text.partition(" ")
    fields = names.split("/")
    if not rest or not all(n in LABELS for n in fields):
        return f"Invalid setting: {text}"
    return f"Invalid setting: {' / '.join(LABELS[n] for n in fields)}, `{names}`, {rest}"


@dataclass(frozen=True)
class FormCheck:
    """What the form's values do now: their config or the setting that is not valid, and the plan
    on the bench (of the last valid values while one is not)."""
    config: Config | None          # None while a setting is invalid
    error: str | None              # the setting that is not valid, in one sentence
    plan: recipe.Plan | None       # on the bench; None for a CSV (counted when its run starts)
    info: dict | None              # the bench's data record
    stale: bool = False            # the plan is of the last valid values, not of these

_LAST_PLAN = "_train_last_plan"


def check_form(source: str) -> FormCheck:
    """Check the form's values (every rerun, so that a fixed field clears its error at once) and plan
    them on the bench (``recipe.plan`` as given: the form holds every field)."""
    ss = st.session_state
    try:
        config, error = config_from_state(), None
    except ValueError as err:
        config, error = None, setting_message(err)
    if source != SOURCES[0]:
        return FormCheck(config, error, None, None)
    if config is None:
        last = ss.get(_LAST_PLAN)
        return FormCheck(None, error, *(last or (None, None)), stale=last is not None)
    info = data_info_for("synthetic", int(ss[BENCH_KEYS["bench_seed"]]), float(ss[BENCH_KEYS["bench_hours"]]))
    n = compute.train_window_count(compute.info_key(info), json.dumps(config.to_dict(), sort_keys=True))
    plan = recipe.plan(config, n, "paper")
    ss[_LAST_PLAN] = (plan, info)
    return FormCheck(config, None, plan, info)


def plan_caption(check: FormCheck) -> str:
    """The plan (``complexndm_core.training.recipe``): steps, epochs, batch, learning rate and which
    rule chose them; empty for a CSV, whose windows are counted when its run starts."""
    if check.plan is None:
        return ""
    preset = st.session_state.get(PRESET_KEY, "")
    if preset in PRESETS:
        learn = TRAIN_PRESETS[PRESETS[preset]].recipe == "learn"
        rule = f"the values of the preset '{preset}'" + (" (the learn recipe's plan)" if learn else "")
    else:
        rule = "the form's values, as set"
    text = check.plan.describe(rule=rule) + "."
    return f"The last valid settings' {text}" if check.stale else text[:1].upper() + text[1:]


def mode_caption() -> str:
    """Which mode the form's mode becomes here, for its estimation length and batch."""
    try:
        L = int(st.session_state.get(key("estimation_length"), Config().estimation_length))
        B = int(st.session_state.get(key("batch_size"), Config().batch_size))
    except (TypeError, ValueError):
        L, B = Config().estimation_length, Config().batch_size
    mode = st.session_state.get(key("mode"), "auto")
    try:
        concrete = resolve_mode(mode, L, B)
    except ValueError:
        return ""
    if mode != "auto":
        return f"mode **{mode}**"
    return f"mode **{mode}** runs as **{concrete}** here (L = {L}, batch {B})"


def form_estimate(check: FormCheck, runs_root) -> Estimate | None:
    """The expected duration of the plan (the core's ``training.estimate``); ``None`` for a CSV."""
    if check.plan is None:
        return None
    return estimate(check.plan.config, check.plan.total_steps, check.info["source"], runs_root,
                    bench_jobs.bench_results(), cache_on=bool(jax.config.jax_compilation_cache_dir),
                    data_info=check.info)


def duration_caption(check: FormCheck, runs_root) -> None:
    """The expected duration of the form's run, part by part (a caption)."""
    found = form_estimate(check, runs_root)
    if found is not None:
        st.caption(("The last valid settings' e" if check.stale else "E") + found.describe()[1:])


# --------------------------------------------------------------------------- the data source

def data_source(disabled: bool) -> tuple[str, str | None, Any]:
    """The data-source widgets; ``(source, problem, upload)``. ``problem`` is why Start would be refused
    (shown here: an error for bad data, a hint when nothing is chosen yet); an upload is size-checked and
    its header validated before any work starts."""
    source = st.radio("Data source", SOURCES, key=SOURCE_KEY, horizontal=True, disabled=disabled,
                      persist_state="session")
    problem, upload = None, None
    if source == SOURCES[0]:
        c1, c2 = st.columns(2)
        c1.number_input("Bench seed", min_value=0, max_value=2 ** 31 - 1, step=1, key=BENCH_KEYS["bench_seed"],
                        disabled=disabled, persist_state="session",
                        help="Seed of the simulated test bench (pmsm_bench): the same seed gives the same profiles.")
        c2.number_input("Bench hours", min_value=9.0, max_value=200.0, step=1.0, key=BENCH_KEYS["bench_hours"],
                        disabled=disabled, persist_state="session",
                        help="Total simulated hours; profiles 58 (2 h), 65 (4 h) and 72 (2.5 h) are always held out.")
    elif source == SOURCES[1]:
        path = st.text_input("CSV path (Kaggle column names)", key=PATH_KEY, disabled=disabled,
                             persist_state="session", placeholder="/data/measures_v2.csv")
        if not path.strip():
            problem = "Enter the path of a CSV file."
        else:
            try:
                validate_csv_header(Path(path.strip()).expanduser(), max_bytes=None)
            except DataError as err:
                problem = str(err)
    else:
        upload = st.file_uploader("CSV file (Kaggle column names)", type=["csv"], key=UPLOAD_KEY,
                                  max_upload_size=jobs.MAX_UPLOAD_MB, disabled=disabled,
                                  help=f"At most {jobs.MAX_UPLOAD_MB} MB; the header is checked before anything runs.")
        if upload is None:
            problem = "Choose a CSV file to upload."
        elif upload.size > jobs.MAX_UPLOAD_BYTES:
            problem = (f"File '{upload.name}' is {upload.size / 2 ** 20:.1f} MiB, above the limit of "
                       f"{jobs.MAX_UPLOAD_MB} MiB.")
        else:
            try:
                validate_csv_header(upload, max_bytes=jobs.MAX_UPLOAD_BYTES)
            except DataError as err:
                problem = str(err)
    if problem and problem.startswith(("Enter", "Choose")):
        st.info(problem, icon=":material/info:")
    elif problem:
        st.error(problem, icon=":material/error:")
    return source, problem, upload


def start_run(registry: jobs.JobRegistry, source: str, problem: str | None, upload, *,
              rerun: bool = False) -> str:
    """Check the form, and start ``complexndm train`` on a fresh run folder with its values (``rerun``:
    logging live to a Rerun relay served on 127.0.0.1, shown below); returns the run id, or raises
    ``ValueError`` with the reason when Start is refused (nothing is made then)."""
    try:
        config = config_from_state()
    except ValueError as err:
        raise ValueError(setting_message(err)) from None
    if problem:
        raise ValueError(problem)
    ss = st.session_state
    run_id = jobs.new_run_id()
    folder = jobs.run_path(run_id)
    if source == SOURCES[0]:
        info = data_info_for("synthetic", int(ss[BENCH_KEYS["bench_seed"]]), float(ss[BENCH_KEYS["bench_hours"]]))
    elif source == SOURCES[1]:
        info = data_info_for(str(Path(ss[PATH_KEY].strip()).expanduser()))
    else:
        info = data_info_for(str(jobs.save_upload(upload, jobs.upload_path(run_id))))
    grpc = page = None
    if rerun:
        grpc, page = runs_ui.viewer_registry().relay(f"train|{run_id}")
    registry.start(folder, config, info, rerun=grpc, viewer_url=page)
    return run_id
