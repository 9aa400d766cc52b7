"""Values the diagnosis options accept, in a module without heavy imports so that the command line
offers them as choices without loading torch."""

METHODS = ("output", "equation")  # residuals the candidate effects are ranked on (see screening)
INITIAL_STATES = ("rest", "measured", "fitted")  # states each run is simulated from (see simulate)
