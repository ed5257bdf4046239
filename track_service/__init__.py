"""Track irregularities and wheel–rail contact for railcosim, served over Eclipse Zenoh."""
