"""Imported by the runner's fork server (:func:`~mhe_drive.experiments.workers.start_fork_server`):
importing it loads the compiled kernels of the common estimators
(:func:`~mhe_drive.experiments.workers.warm_kernels`), which every worker forked from the
server then has. Nothing else imports it."""

from mhe_drive.experiments.workers import warm_kernels

WARM_SECONDS = warm_kernels()
