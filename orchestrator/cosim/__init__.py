"""The co-simulation itself: the coupling schemes and the compiled master step (the algorithms),
the monolithic reference, static equilibrium, the vehicle FMU's interface check, and the
observers a run tells of each step."""
