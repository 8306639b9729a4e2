"""Offline simulation on the core: closed loop, Monte-Carlo, continuous reference, plots."""
