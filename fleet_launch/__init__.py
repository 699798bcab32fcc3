"""Running missions: the orchestrator (``run_fleet``: node processes, the agents one process
per CPU by default, with ``mission_args``, ``supervise`` and ``progress``), the in-process
runner (``inprocess``: every node on one executor), the Table 3 campaign (``table3``) and the
benchmark (``bench``, with ``procfs``)."""
