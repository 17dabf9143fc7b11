"""Imported by the runner's fork server (:func:`~mhe_drive.experiments.workers.start_fork_server`):
importing it loads the compiled kernels of the run's estimators (or of the common ones)
(:func:`~mhe_drive.experiments.workers.warm_kernels`), which every worker forked from the
server then has. Nothing else imports it. A failure leaves the workers cold, never the server
dead (an exception other than ImportError in a preload would end it)."""

from mhe_drive.experiments.workers import preload_specs, warm_kernels

try:
    WARM_SECONDS = warm_kernels(preload_specs())
except Exception:  # noqa: BLE001 - warming is only an optimization
    WARM_SECONDS = float("nan")
