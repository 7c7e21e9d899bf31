"""Folders smcarm owns (manifest, lock, atomic writes), figures, reports."""
