"""Rerun recordings and replay: the only package that imports rerun."""
