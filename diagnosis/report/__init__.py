"""The demo's report and figures (rendering only)."""
