"""Protocol constants that need no MAVLink dialect: the standard surface pressure and the
manoeuvre command's defaults, light enough for the command line's help to show them."""

STANDARD_SURFACE_HPA = 1013.25

# MAV_CMD_USER_1 parameters 2..7 when the sender leaves them 0 (docs/ground-station.md):
# duration s, band top m, band bottom m, level min %, level max %, seed
MANOEUVRE_DEFAULTS = (600.0, 2.0, 8.0, 10.0, 90.0, 1.0)
