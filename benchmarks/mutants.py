"""Deliberate breaks of the code, each of which some test must catch.

Every mutant is a textual patch of one file: a wrong formula (eq. 8's recurrence, eq. 9's loss,
the ring init, a baseline), a guard switched off (the NaN guard, the pair scan's concrete mode), or a
rule dropped (the best epoch, the eigenvalues' optimizer group, the mode shares' weights, the
learning-rate schedule, the mode table's lookup, the summary's test windows, the one run-folder
writer's summary in a sweep's model runs). For each one the tracked files of the tree are copied
to a scratch folder, the patch is applied there (the tree itself is never touched), and only the
test files that must catch it run (``pytest -x``). A mutant is caught when a test fails; one whose
tests all pass survived, and the script then exits 1.

    python benchmarks/mutants.py                # every mutant
    python benchmarks/mutants.py --list         # names, files and test files only
    python benchmarks/mutants.py NAME [NAME..]  # some of them
    python benchmarks/mutants.py --baseline     # first run each test file on the unpatched copy

The slow ones train small models; run them under the machine's heavy-work lock where one is shared.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str                     # the break, in words
    file: str                     # relative to the repository root
    old: str                      # must occur exactly once in the file
    new: str
    tests: tuple[str, ...]        # the test files that must catch it


MUTANTS = (
    Mutant("best-is-every-epoch", "train._fit takes every epoch as the best (better = True)",
           "complexndm_core/training/loop.py", "better = (vals < prog.best_val) & prog.ok", "better = prog.ok.copy()",
           ("tests/test_train.py", "tests/test_step.py")),
    Mutant("no-eigen-group", "step.make_optimizer without the eigenvalues' group (rate x scale, no decay)",
           "complexndm_core/training/step.py", "    if config.eigen_lr_scale == 1.0:\n        return main",
           "    if True:\n        return main", ("tests/test_recipe.py", "tests/test_step.py")),
    Mutant("shares-unweighted", "diagnostics.mode_shares with weights of one instead of |C| * rms|x|",
           "complexndm_core/readouts/diagnostics.py", "w = c * size[:, None]", "w = np.ones_like(c)",
           ("tests/test_diagnostics.py", "tests/test_report.py")),
    Mutant("eq8-serial-rotation", "eq. 8's recurrence rotating by conj(lambda) in the serial scan",
           "complexndm_core/model/recurrence.py", "lr * xi + li * xr + ui", "lr * xi - li * xr + ui",
           ("tests/test_recurrence.py", "tests/test_model.py")),
    Mutant("eq8-fused-rotation", "eq. 8's recurrence rotating by conj(lambda) in the fused training scan",
           "complexndm_core/model/network.py", "di = (lr - 1.0) * xi + li * xr + bi[k]", "di = (lr - 1.0) * xi - li * xr + bi[k]",
           ("tests/test_model.py",)),
    Mutant("eq9-no-stopgrad", "eq. 9 without the stop-gradient on l_inf / l_smth",
           "complexndm_core/model/losses.py", "scale = jax.lax.stop_gradient(l_inf / jnp.maximum(l_smth, jnp.finfo(l_smth.dtype).tiny))",
           "scale = l_inf / jnp.maximum(l_smth, jnp.finfo(l_smth.dtype).tiny)", ("tests/test_model.py",)),
    Mutant("eq9-q-ignored", "eq. 9 weighting the smoothness term by 1 whatever Q > 0 is",
           "complexndm_core/model/losses.py", "jnp.where(q > 0, q * scale, jnp.zeros_like(scale))",
           "jnp.where(q > 0, scale, jnp.zeros_like(scale))", ("tests/test_model.py",)),
    Mutant("ring-uniform-radius", "the ring init drawing |lambda| uniform instead of |lambda|^2 (section III-B)",
           "complexndm_core/model/eigen.py", "r2 = u1 * (r_max ** 2 - r_min ** 2) + r_min ** 2",
           "r2 = (u1 * (r_max - r_min) + r_min) ** 2", ("tests/test_eigen.py", "tests/test_analysis.py")),
    Mutant("nan-guard-off", "the guarded update keeping a step whose loss or parameters are not finite",
           "complexndm_core/training/step.py", "    ok = finite & active\n", "    ok = (finite | True) & active\n",
           ("tests/test_step.py",)),
    Mutant("persistence-first-past", "persistence holding the first past temperature, not the last",
           "complexndm_core/data/baselines.py", "last = y_past[:, -n_targets:]", "last = y_past[:, :n_targets]",
           ("tests/test_baselines.py",)),
    Mutant("linear-sees-y1", "the linear baseline's y_0 taken one row late (the first estimated step)",
           "complexndm_core/data/baselines.py", "return np.asarray(starts, np.int64) + P - 1",
           "return np.asarray(starts, np.int64) + P + 0",
           ("tests/test_baselines.py",)),
    Mutant("cosine-ends-early", "the cosine decay ending at T - W instead of T (then flat at end_lr)",
           "complexndm_core/training/step.py", "decay_steps=max(total_steps, warmup + 1)",
           "decay_steps=max(total_steps - warmup, warmup + 1)", ("tests/test_train.py",)),
    Mutant("auto-ignores-batch", "auto reading the nearest measured length whatever the batch",
           "complexndm_core/model/recurrence.py", "(abs(math.log2(batch / key[1])) if batch else 0.0)", "0.0",
           ("tests/test_recurrence.py",)),
    Mutant("no-rescue", "a call of steps keeping no parameters to go back to after a non-finite loss",
           "complexndm_core/training/step.py", "lost = c[\"active\"] & ~ok & ~jnp.isfinite(m[\"loss\"])",
           "lost = c[\"active\"] & ~ok & False", ("tests/test_step.py",)),
    Mutant("call-crosses-snapshot", "a call of steps running past a snapshot step",
           "complexndm_core/training/loop.py", "n = min(self.n, plan.steps_per_epoch - done, every - self.prog.step % every)",
           "n = min(self.n, plan.steps_per_epoch - done)", ("tests/test_calls.py",)),
    Mutant("summary-half-windows", "the test metrics over the first half of the test windows only",
           "complexndm_core/training/step.py",
           "    return error_metrics(y_hat * TEMPERATURE_SCALE, y * TEMPERATURE_SCALE, TARGET_COLS)",
           "    h = max(1, y.shape[0] // 2)\n"
           "    return error_metrics(y_hat[..., :h, :, :] * TEMPERATURE_SCALE, y[:h] * TEMPERATURE_SCALE, TARGET_COLS)",
           ("tests/test_train.py",)),
    Mutant("scan-runs-auto", "the pair scan running 'auto' (or any unknown mode) as the serial scan",
           "complexndm_core/model/recurrence.py", "    if mode not in CONCRETE_MODES:\n", "    if False:\n",
           ("tests/test_recurrence.py",)),
    Mutant("sweep-run-own-summary", "a sweep's model runs leaving out the trainer's error by step in the window",
           "complexndm_core/sweeps/run.py", "    summary.update(persistence_ratio=",
           "    summary.pop(\"by_step\")\n    summary.update(persistence_ratio=", ("tests/test_sweeps.py",)),
)


def tracked_files(root: Path = ROOT) -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, check=True, capture_output=True).stdout
    return [p for p in out.decode().split("\0") if p and (root / p).is_file()]


def scratch_copy(dest: Path, root: Path = ROOT) -> Path:
    """The tracked files of ``root`` as they are in the working tree, copied under ``dest``."""
    for rel in tracked_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)
    return dest


def apply(m: Mutant, tree: Path) -> None:
    path = tree / m.file
    text = path.read_text()
    if text.count(m.old) != 1:
        raise SystemExit(f"mutant {m.name}: the text to patch occurs {text.count(m.old)} times in {m.file} "
                         f"(the list is stale)")
    path.write_text(text.replace(m.old, m.new))


def run_tests(tree: Path, tests, timeout_s: float) -> tuple[int, float, str]:
    """``(pytest exit code, seconds, last output line)`` of ``tests`` run inside ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    # one XLA cache for every copy (keyed by the program: a mutated program never hits an old entry)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / "test-output" / "jax-cache"))
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:xdist", "-p", "no:cacheprovider", *tests]
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return -1, time.monotonic() - t0, f"timed out after {timeout_s:g} s"
    lines = [line for line in p.stdout.splitlines() if line.strip()]
    return p.returncode, time.monotonic() - t0, lines[-1] if lines else p.stderr.strip()[-200:]


def verdict(rc: int) -> str:
    return {0: "SURVIVED", 1: "caught"}.get(rc, f"error (pytest exit {rc})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="mutants to run (default: all)")
    p.add_argument("--list", action="store_true", help="print the mutants and exit")
    p.add_argument("--baseline", action="store_true", help="first check that the unpatched copy passes")
    p.add_argument("--timeout-s", type=float, default=1200.0, help="per mutant")
    args = p.parse_args(argv)
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    unknown = set(args.names) - {m.name for m in MUTANTS}
    if unknown:
        p.error(f"unknown mutant(s): {', '.join(sorted(unknown))}")
    if args.list:
        for m in chosen:
            print(f"{m.name:24s} {m.file:32s} {' '.join(m.tests)}\n{'':24s} {m.what}")
        return 0
    with tempfile.TemporaryDirectory(prefix="complexndm-mutants-") as tmp:
        clean = scratch_copy(Path(tmp) / "clean")
        if args.baseline:
            files = sorted({t for m in chosen for t in m.tests})
            rc, secs, last = run_tests(clean, files, args.timeout_s)
            print(f"baseline ({' '.join(files)}): {'passes' if rc == 0 else 'FAILS'} in {secs:.0f} s: {last}",
                  flush=True)
            if rc != 0:
                return 2
        rows = []
        for m in chosen:
            tree = Path(tmp) / m.name
            shutil.copytree(clean, tree)
            apply(m, tree)
            rc, secs, last = run_tests(tree, m.tests, args.timeout_s)
            shutil.rmtree(tree, ignore_errors=True)
            rows.append((m, rc))
            print(f"{verdict(rc):9s} {m.name:24s} {secs:5.0f} s  {m.what}\n{'':9s} {' '.join(m.tests)}: {last}",
                  flush=True)
    survived = [m.name for m, rc in rows if rc == 0]
    broken = [m.name for m, rc in rows if rc not in (0, 1)]
    print(f"\n{len(rows) - len(survived) - len(broken)} of {len(rows)} mutants caught"
          + (f"; survived: {', '.join(survived)}" if survived else "")
          + (f"; errors: {', '.join(broken)}" if broken else ""))
    return 1 if survived or broken else 0


if __name__ == "__main__":
    sys.exit(main())
