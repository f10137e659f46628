"""Run folders: where they live, reading one back, the one writer of their files.

``folder``: ``Run`` (a folder read back, each file checked), the lock and the roots; ``writer``: ``RunFolder``
and ``write_status``, which write every file of a run folder (``status.json`` of a sweep's too)."""
from complexndm_core.common.files import CheckpointError
from complexndm_core.runs.folder import (LOCK_NAME, NO_CACHE_ENV, RUNS_ENV, Run, RunFolderError, claim_run,
                                        compile_cache_dir, data_cache_dir, list_runs, lock_owner, new_run_name,
                                        release_run, runs_root)
from complexndm_core.runs.writer import EVALUATING, RunFolder, run_summary, write_status

__all__ = ["EVALUATING", "LOCK_NAME", "NO_CACHE_ENV", "RUNS_ENV", "CheckpointError", "Run", "RunFolder",
           "RunFolderError", "claim_run", "compile_cache_dir", "data_cache_dir", "list_runs", "lock_owner",
           "new_run_name", "release_run", "run_summary", "runs_root", "write_status"]
