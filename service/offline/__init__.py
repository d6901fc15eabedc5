"""Offline tools: closed-loop simulation, metrics, plots, Monte-Carlo, design, identification, replay."""
