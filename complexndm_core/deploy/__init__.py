"""A trained run out of Python: the streaming observer, its export and checks.

The streaming observer (``observer``), replays of recorded profiles
through it (``replay``), its two programs exported as ONNX or StableHLO (``export``), and what an export
is checked against and costs (``verify``)."""
from complexndm_core.deploy.export import FORMATS, ExportError, export_run, load_export
from complexndm_core.deploy.observer import Observer, ObserverError, ObserverState, observer_model
from complexndm_core.deploy.replay import ANCHORS, ProfileReplay, recording, replay
from complexndm_core.deploy.verify import TOLERANCE_K, VerificationError

__all__ = ["ANCHORS", "FORMATS", "TOLERANCE_K", "ExportError", "Observer", "ObserverError", "ObserverState",
           "ProfileReplay", "VerificationError", "export_run", "load_export", "observer_model", "recording", "replay"]
