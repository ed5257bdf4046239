"""The 25-DOF railway vehicle as an FMI 3.0 / FMI 2.0 co-simulation FMU, and its modal analysis."""
