"""Offline tools: closed-loop simulation, metrics, plots, Monte-Carlo, LQR design,
identification and replay."""
