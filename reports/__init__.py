"""Tables, plots and HTML pages built from score outputs (reads results only)."""
