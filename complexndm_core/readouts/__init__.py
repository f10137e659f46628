"""What a trained run says: evaluation, profiles, anatomy, surgery, what-if.

Its data and evaluation (``experiment``), whole-profile estimates and modes
(``diagnostics``), the ring's statistics (``analysis``), tables (``report``), where it errs (``anatomy``), edits of
its modes (``surgery``) and its temperatures over a made-up drive cycle (``cycles``, ``whatif``; several runs and
the band they span: ``ensemble``)."""
from complexndm_core.readouts.anatomy import Anatomy, run_anatomy
from complexndm_core.readouts.cycles import Cycle, read_cycle, saved_cycles, save_cycle
from complexndm_core.readouts.ensemble import Ensemble, same_plan_runs
from complexndm_core.readouts.diagnostics import ProfileEstimate, eigenvalues_np, estimate_profile
from complexndm_core.readouts.experiment import RunData, data_info_for, evaluate_run, load_run, prepare_data
from complexndm_core.readouts.surgery import Edit, ablation_curve, apply_edits, parse_edit, save_edited_run
from complexndm_core.readouts.whatif import WhatIf, run_whatif

__all__ = ["Anatomy", "Cycle", "Edit", "Ensemble", "ProfileEstimate", "RunData", "WhatIf", "ablation_curve",
           "apply_edits", "data_info_for", "eigenvalues_np", "estimate_profile", "evaluate_run", "load_run",
           "parse_edit", "prepare_data", "read_cycle", "run_anatomy", "run_whatif", "same_plan_runs", "save_cycle",
           "save_edited_run", "saved_cycles"]
