"""fusion-replay's fusion modules: filters, projections, networks, evidence fusion, trackers."""
