"""A sweep's results read back: the plain-text summary of ``complexndm sweep`` and the newest
``results.json`` of a kind under the runs folders."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from complexndm_core.sweeps.claims import p_text
from complexndm_core.sweeps.kinds import REGIMES, sweep_kind
from complexndm_core.sweeps.summaries import LABELS, ordering_counts


def format_summary(res: dict) -> str:
    """Plain-text table of a sweep's results with the paper's numbers, the baselines, the drift, the
    claims tested and the orderings."""
    lines = list(sweep_kind(res["kind"]).lines(res))
    conv, base = res.get("convergence"), res.get("baselines", {})
    if conv and "persistence" in base:
        lin = base.get("linear")
        lines.append(f"beat persistence ({base['persistence']['test_rmse_K']:.3f} K on the same test windows"
                     + (f"; the linear baseline {lin['test_rmse_K']:.3f} K" if lin else "") +
                     f"): {conv['beat']} of {conv['n']} models")
        for f in conv["failed"]:
            lines.append("  not converged: " + ", ".join(f"{k} {f[k]:g}" for k in LABELS if f.get(k) is not None)
                         + f": {f['test_rmse_K']:.3f} K ({f['persistence_ratio']:.2f}x persistence)")
    d = res.get("drift")
    if d:
        lines.append(f"drift from the ring: {100 * d['in_wedge_mean']:.0f} % of eigenvalues still in the wedge "
                     f"(fewest in a model {100 * d['in_wedge_min']:.0f} %), median |Δλ| {d['moved_median']:.3g}, "
                     f"largest {d['moved_max']:.3g}, median phase drift {d['phase_drift_median']:.3g} rad; "
                     f"'the eigenvalues do not significantly deviate': {d['verdict']} "
                     f"(KS, Fisher over {d['n_models']} models: {p_text(d['p_r2'])} for |λ|², {p_text(d['p_phase'])} for the phase)")
    if res.get("claims"):
        counts = res.get("claim_counts") or ordering_counts(res["claims"])
        lines.append(f"the paper's claims ({counts['holds']} hold, {counts['not significant']} not significant, "
                     f"{counts['reversed']} reversed; one-sided at 5 %, effect: Hodges-Lehmann shift with the "
                     f"test's own 90 % interval; p_BH: Benjamini-Hochberg over the list):")
        for c in res["claims"]:
            unpaired = c.get("unpaired")
            other = (f"; unpaired Mann-Whitney p {unpaired['p']:.2g}"
                     if unpaired and c["result"] and unpaired["test"] != c["result"]["test"] else "")
            lines.append(f"  {c['claim']}: {c['reading']}{claim_interval(c['result'])}, p_BH {_p_or_dash(c['p_bh'])}"
                         + other)
    lines.append("orderings: " + ", ".join(f"{k}={v}" for k, v in res.get("orderings", {}).items()))
    steps = [ch["s_per_step"] for ch in res.get("chunks", []) if "s_per_step" in ch]
    per_step = f", {1e3 * float(np.median(steps)):.0f} ms a step (median over chunks of {res['chunk']})" if steps else ""
    lines.append(f"{res['n_models']} models, wall {res.get('wall_s', 0):.0f} s{per_step}")
    return "\n".join(lines)


def _p_or_dash(p) -> str:
    return "-" if p is None else f"{p:.2g}"


def claim_interval(r: dict | None) -> str:
    """``"  [test, effect +0.123 (90 % interval +0.01 to +0.25)]"``, or ``""`` for an untested claim."""
    if not r:
        return ""
    end = lambda v, sign: ("-inf" if sign < 0 else "+inf") if v is None else f"{v:+.3g}"
    return (f"  [{r['test']}, {r.get('effect_name', 'effect')} {r['effect']:+.3g} "
            f"({100 * r['ci_level']:.0f} % interval {end(r['ci'][0], -1)} to {end(r['ci'][1], 1)})]")


def find_results(roots, kind: str) -> list[Path]:
    """``results.json`` files of sweep ``kind`` under ``roots`` (recursively), newest first; a sweep
    that is a part of a larger job (``part_of``) is left out."""
    found = []
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for p in root.rglob("results.json"):
            try:
                res = json.loads(p.read_text())
                if res.get("kind") == kind and not res.get("part_of"):
                    found.append(p)
            except (OSError, ValueError):
                continue
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


def newest_by_regime(roots, kind: str) -> dict:
    """``{regime: (path, results)}``: the newest sweep of ``kind`` with a finished model in each regime
    (:data:`REGIMES` order) under ``roots``; a regime without one is absent."""
    out = {}
    for p in find_results(roots, kind):
        try:
            res = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        regime = res.get("regime")
        if regime in REGIMES and regime not in out and res.get("models"):
            out[regime] = (p, res)
    return {r: out[r] for r in REGIMES if r in out}
