"""The pure control core: observer, reference, controllers, safety governor, the tick."""
