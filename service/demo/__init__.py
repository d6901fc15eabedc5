"""`fathom demo`: the SITL vehicle and the service as real processes, flown from shore.

A small application of the shore wing, built from the parts the operator's tools use: the
ground-station client (`service.gcs.client`), the console's panels (`service.console.view`),
the recorder's tick-log reader (`service.offline.replay.read_ticks`), the offline metrics and
the one plotting module. `flight.py` flies, `summary.py` judges, `cli.py` is the command.
"""
