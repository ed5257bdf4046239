"""What is computed from a run: ride and safety indices (Sperling, Nadal, wheel unloading,
Prud'homme), comparison against the monolithic reference, the frequency response of the
linearised vehicle, and the modal command."""
