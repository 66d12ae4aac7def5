"""`afford study`: the paper's results section as one resumable command (plan, runner, report)."""
