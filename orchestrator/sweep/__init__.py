"""`railcosim sweep`: sweep files (file.py), their cases (case.py) run on Dask (runner.py), the
results table (table.py), amplitude-against-speed lines and plots (lines.py, plots.py) with the
modal critical speeds (modal.py); packaged sweeps in packaged/."""
