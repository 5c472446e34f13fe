"""fusion-replay's metrics: scoring products against ground truth, formats, tables, reports."""
