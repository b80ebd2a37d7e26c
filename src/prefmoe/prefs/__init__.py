"""Preference pools: labeled pairs of segments, their files, real crowd imports and the simulated crowd."""

from prefmoe.prefs.pool import PreferencePool

__all__ = ["PreferencePool"]
