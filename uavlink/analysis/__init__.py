"""What a log says about a run: the report (metrics and figures, docs/reference/report-json.md)
and ``verify`` (re-running the control law on a log, docs/verify.md)."""
