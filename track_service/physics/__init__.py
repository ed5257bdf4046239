"""The track's physics: irregularities, wheel-rail contact (Hertz, Kalker, Vermeulen-Johnson),
their parameters and the model that composes them (TrackModel), checked against the configure
schema (validation)."""
