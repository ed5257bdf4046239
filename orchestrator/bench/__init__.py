"""`railcosim bench`: the performance table (table.py) and the libcosim row (libcosim_master.py).
`python -m orchestrator.bench ROW` runs one row in a process of its own."""
