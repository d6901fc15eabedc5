"""The simulated world: truth plant, sensors, sea floor, disturbances and the scenario catalog.

It never runs Fathom's controller; `service.offline.closed_loop` joins the two.
"""
